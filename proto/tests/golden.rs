//! Pins the wire format: the encoded bytes of one fully populated instance of
//! every message, and the field numbers and types of the whole schema.
//!
//! A deliberate wire change is made by running
//! `UPDATE_GOLDEN=1 cargo test -p pour-proto --test golden` and committing the
//! diff of `tests/golden/`, where a reviewer sees it.

use std::path::PathBuf;

use pour_proto::v1::*;
use pour_proto::{Message, Name};

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

fn updating() -> bool {
    std::env::var_os("UPDATE_GOLDEN").is_some()
}

/// Compares `actual` with the pinned file, or rewrites it when updating.
fn check_pinned(file: &str, actual: &str) {
    let path = golden_dir().join(file);
    if updating() {
        std::fs::create_dir_all(golden_dir()).unwrap();
        std::fs::write(&path, actual).unwrap();
        return;
    }
    let pinned = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e}; run with UPDATE_GOLDEN=1", path.display()));
    assert_eq!(
        pinned.trim_end(),
        actual.trim_end(),
        "wire format of {file} changed"
    );
}

/// Encodes `msg`, compares with the pinned bytes and checks that they decode back.
fn pin<M: Message + Name + Default + PartialEq + std::fmt::Debug>(msg: M) {
    pin_variant("", msg);
}

/// As [`pin`], for a second instance of the same message (`variant` names it).
fn pin_variant<M: Message + Name + Default + PartialEq + std::fmt::Debug>(variant: &str, msg: M) {
    let bytes = msg.encode_to_vec();
    check_pinned(&format!("{}{variant}.hex", M::NAME), &hex::encode(&bytes));
    let decoded = M::decode(bytes.as_slice()).unwrap();
    assert_eq!(decoded, msg, "{} does not round-trip", M::NAME);
}

fn container() -> ContainerSpec {
    ContainerSpec {
        id: "c1".into(),
        name: "glass 1".into(),
        material: Material::Glass as i32,
        height_mm: 127.0,
        volume_ml: 460.0,
        profile: vec![
            ProfilePoint {
                height_mm: 0.0,
                radius_mm: 33.0,
            },
            ProfilePoint {
                height_mm: 127.0,
                radius_mm: 35.5,
            },
        ],
        mass_g: 250.0,
    }
}

fn target_mm() -> Target {
    Target::h_air_mm(60.0)
}

#[test]
fn audio_frame() {
    pin(AudioFrame {
        pcm_s16le: vec![0x01, 0x00, 0xff, 0x7f],
        sample_rate_hz: 16_000,
        first_sample_time_ns: 1_765_000_000_123_456_789,
        sequence: 42,
        first_sample_index: 10_752,
        device: "sim".into(),
    });
}

#[test]
fn wrench_batch() {
    let w = Wrench {
        force_x_n: -0.81,
        force_y_n: -27.8,
        force_z_n: 19.3,
        torque_x_nm: -0.48,
        torque_y_nm: -0.91,
        torque_z_nm: 0.0077,
    };
    pin(w);
    pin(WrenchBatch {
        samples: vec![w, w],
        sample_rate_hz: 500.0,
        first_sample_time_ns: 1_765_000_000_000_000_000,
        sequence: 7,
        first_sample_index: 70,
        sensor_status: 0x8000_0000,
        lost_samples: 3,
    });
}

#[test]
fn scale_reading() {
    pin(ScaleReading {
        mass_g: 123.4,
        stable: true,
        time_ns: 1_765_000_001_000_000_000,
        sequence: 9,
        net: true,
    });
}

#[test]
fn height_estimate() {
    pin(HeightEstimate {
        h_air_mm: 61.5,
        h_air_smoothed_mm: 60.9,
        liquid_height_mm: 66.1,
        volume_ml: Some(240.5),
        dh_air_dt_mm_s: -3.25,
        model_id: "mpnet@1".into(),
        acquisition_time_ns: 1_765_000_002_000_000_000,
        published_time_ns: 1_765_000_002_001_500_000,
        sequence: 1234,
        degraded: true,
        pour_id: 5,
        sigma_mm: 1.75,
        weights: Some(SourceWeights {
            model: 0.25,
            scale: 0.5,
            physics: 0.25,
        }),
        model_outvoted: true,
        resonance_hz: 812.5,
    });
}

#[test]
fn container_messages() {
    pin(ProfilePoint {
        height_mm: 10.0,
        radius_mm: 33.2,
    });
    pin(container());
    pin(ContainerProfile {
        container_id: "c1".into(),
        pour_id: 5,
        fit_coefficients: vec![33.0, 0.02, -0.0001],
        points: container().profile,
        residual_rms_mm: 0.8,
        valid_from_mm: 5.0,
        valid_to_mm: 110.0,
        r#final: true,
        time_ns: 1_765_000_003_000_000_000,
        mean_radius_error_mm: Some(1.1),
    });
}

#[test]
fn control_messages() {
    pin(target_mm());
    pin_variant(
        ".volume",
        Target {
            value: Some(target::Value::VolumeMl(250.0)),
        },
    );
    pin(PourStatus {
        state: PourState::Done as i32,
        target: Some(target_mm()),
        target_h_air_mm: 60.0,
        pour_id: 5,
        time_ns: 1_765_000_004_000_000_000,
        pour_started_ns: 1_765_000_000_000_000_000,
        stop_sent_ns: 1_765_000_003_000_000_000,
        settled_ns: 1_765_000_003_900_000_000,
        fault_reason: "audio stalled for 180 ms".into(),
        stop_latency_ms: 410.0,
        container_id: "c1".into(),
        sequence: 77,
        final_h_air_mm: 60.4,
        // Empty and unspecified, so the bytes pinned before these fields
        // existed still hold.
        worker: String::new(),
        stop_cause: 0,
        end_correction: None,
    });
    pin(PourCommand {
        kind: CommandKind::Heartbeat as i32,
        pour_id: 5,
        issued_time_ns: 1_765_000_002_000_000_000,
        deadline_ns: 1_765_000_002_250_000_000,
        sequence: 301,
        issuer: "worker-a".into(),
        // Empty, so the bytes pinned before the mac existed still hold.
        mac: Vec::new(),
    });
    pin(RobotState {
        moving: true,
        time_ns: 1_765_000_002_010_000_000,
        pour_id: 5,
        last_kind: CommandKind::Start as i32,
        last_sequence: 300,
        last_issuer: "worker-a".into(),
        refused_unauthenticated: 2,
        refused_replayed: 1,
        refused_late: 3,
        deadman_stops: 0,
        sequence: 9,
    });
    pin(TargetRequest {
        target: Some(target_mm()),
        start: true,
    });
    pin(TargetReply {
        accepted: true,
        target_h_air_mm: 60.0,
        error: "none".into(),
        state: PourState::Armed as i32,
    });
}

#[test]
fn cell_messages() {
    pin(CellInfo {
        site: "lab".into(),
        cell: "cell-1".into(),
        container: Some(container()),
        liquid: "water".into(),
        pour_height_mm: 310.0,
        audio_sample_rate_hz: 16_000,
        ft_sample_rate_hz: 500.0,
        has_scale: true,
        simulated: true,
        description: "simulated MP-Net cell".into(),
        agents: vec!["sim".into()],
        air_temperature_c: Some(23.5),
    });
    pin(GroundTruth {
        time_ns: 1_765_000_002_000_000_000,
        h_air_mm: 60.2,
        liquid_height_mm: 66.8,
        target_volume_ml: 241.0,
        source_volume_ml: 259.0,
        in_flight_ml: 1.5,
        spilled_ml: 0.25,
        flow_ml_s: 18.5,
        tilt_deg: 95.0,
        target_liquid_mass_g: 241.0,
        source_liquid_mass_g: 259.0,
        f1_hz: 1012.5,
        sequence: 88,
    });
}

#[test]
fn pour_metadata() {
    pin(PourMetadata {
        recipe: "train".into(),
        pour_index: 17,
        seed: 1017,
        simulated: true,
        container: Some(container()),
        liquid: "water".into(),
        source: "S1".into(),
        spout: true,
        pour_height_mm: 310.0,
        initial_fill_mm: 12.5,
        stop_fraction: 0.9,
        noise_kind: "pr2".into(),
        snr_db: 5.0,
        speaker_distances_m: vec![1.0, 1.5],
        mic_rate_hz: 44_100,
        params: [("acoustic.end_correction".to_owned(), 0.61)]
            .into_iter()
            .collect(),
        site: "sim".into(),
        cell: "cell-0".into(),
    });
}

/// Every message, field, number and type of the compiled schema: catches a
/// renumbered field even where a golden instance leaves it at its default.
#[test]
fn schema_field_numbers() {
    let mut lines = Vec::new();
    for file in pour_proto::file_descriptor_set().file {
        let package = file.package().to_owned();
        for msg in &file.message_type {
            for field in &msg.field {
                let oneof = field
                    .oneof_index
                    .map(|i| format!(" oneof {}", msg.oneof_decl[i as usize].name()))
                    .unwrap_or_default();
                let ty = if field.type_name().is_empty() {
                    format!("{:?}", field.r#type())
                } else {
                    field.type_name().to_owned()
                };
                lines.push(format!(
                    "{package}.{}.{} = {} {:?} {ty}{oneof}",
                    msg.name(),
                    field.name(),
                    field.number(),
                    field.label(),
                ));
            }
        }
        for en in &file.enum_type {
            for value in &en.value {
                lines.push(format!(
                    "{package}.{}.{} = {}",
                    en.name(),
                    value.name(),
                    value.number()
                ));
            }
        }
    }
    lines.sort();
    check_pinned("schema.txt", &lines.join("\n"));
}

#[test]
fn type_names_are_full_protobuf_names() {
    assert_eq!(AudioFrame::full_name(), "pour.v1.AudioFrame");
    assert_eq!(GroundTruth::full_name(), "pour.v1.GroundTruth");
}
