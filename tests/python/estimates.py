"""An independent client of the wire contract: PyPI eclipse-zenoh and
protobuf, with message classes generated from the project's .proto files.

Subscribes to a site's height estimates and prints each decoded one as a JSON
line, until COUNT have arrived or TIMEOUT seconds have passed.

usage: estimates.py ENDPOINT SITE PROTO_DIR COUNT TIMEOUT
"""

import json
import os
import subprocess
import sys
import tempfile
import threading
import time


def generate(proto_dir):
    """Message classes from the project's .proto files (grpcio-tools' protoc)."""
    out = tempfile.mkdtemp(prefix="pour-pb2-")
    files = [os.path.join("pour", "v1", f) for f in sorted(os.listdir(os.path.join(proto_dir, "pour", "v1")))]
    subprocess.run(
        [sys.executable, "-m", "grpc_tools.protoc", f"-I{proto_dir}", f"--python_out={out}", *files],
        check=True,
    )
    sys.path.insert(0, out)


def main():
    endpoint, site, proto_dir, count, timeout = sys.argv[1:6]
    count, timeout = int(count), float(timeout)
    generate(proto_dir)
    import zenoh
    from pour.v1 import estimate_pb2

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    seen = []
    done = threading.Event()

    def on_sample(sample):
        msg = estimate_pb2.HeightEstimate()
        msg.ParseFromString(sample.payload.to_bytes())
        seen.append(1)
        print(json.dumps({
            "key": str(sample.key_expr),
            "h_air_mm": msg.h_air_mm,
            "h_air_smoothed_mm": msg.h_air_smoothed_mm,
            "liquid_height_mm": msg.liquid_height_mm,
            "model_id": msg.model_id,
            "acquisition_time_ns": msg.acquisition_time_ns,
            "sequence": msg.sequence,
        }), flush=True)
        if len(seen) >= count:
            done.set()

    with zenoh.open(conf) as session:
        session.declare_subscriber(f"pour/v1/{site}/*/est/height", on_sample)
        done.wait(timeout)
        time.sleep(0.1)
    sys.exit(0 if len(seen) >= count else 1)


if __name__ == "__main__":
    main()
