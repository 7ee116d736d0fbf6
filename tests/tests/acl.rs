//! The router ACL example enforced by a real Zenoh router (`pour-router`, the
//! workspace's zenoh in router mode, from the same files zenohd reads) over mutual TLS: the
//! configs of deploy/zenoh/acl and deploy/zenoh/tls with certificates from
//! deploy/zenoh/tls/make-certs.sh, on loopback. Only an inference worker's
//! robot commands reach a cell; a cell's agents publish their own cell's
//! sensor keys and no other cell's; a gateway publishes nothing; a cell's
//! spoofed worker token reaches no worker (it would take cells it does not
//! serve); a peer whose certificate another CA signed cannot connect.

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use pour_e2e::netns::router;
use pour_e2e::{Child, repo, wait_for};
use pour_zenoh::ZenohArgs;
use pour_zenoh::zenoh::Session;

/// A deploy config with the test's certificate paths and endpoint.
fn adapted(
    file: &str,
    certs: &Path,
    endpoint: &str,
    client: &str,
    out: &Path,
) -> std::path::PathBuf {
    let text = std::fs::read_to_string(repo().join(file)).unwrap();
    let text = text
        .replace(
            "/etc/pour/tls/client.",
            &format!("{}/{client}.", certs.display()),
        )
        .replace("/etc/pour/tls/", &format!("{}/", certs.display()))
        .replace("tls/0.0.0.0:7448", endpoint)
        .replace("tls/site-router.example:7448", endpoint);
    let path = out.join(format!("{client}.json5"));
    std::fs::write(&path, text).unwrap();
    path
}

async fn open_as(config: &Path) -> Session {
    pour_zenoh::open(&ZenohArgs {
        config: Some(config.to_owned()),
        ..ZenohArgs::default()
    })
    .await
    .unwrap_or_else(|e| panic!("{}: {e}", config.display()))
}

/// Who sent a sample: its one payload byte indexes this.
const SENDERS: [&str; 4] = ["?", "worker", "cell", "gateway"];

#[tokio::test(flavor = "multi_thread")]
async fn the_router_acl_lets_only_workers_command_and_cells_publish_their_own_keys() {
    let dir = tempfile::tempdir().unwrap();
    let certs = dir.path().join("tls");
    let made = std::process::Command::new("bash")
        .arg(repo().join("deploy/zenoh/tls/make-certs.sh"))
        .arg(&certs)
        .args(["localhost", "cell-c1", "inference-w1", "gateway-1"])
        .output()
        .expect("bash runs make-certs.sh");
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    std::fs::copy(certs.join("localhost.key"), certs.join("site-router.key")).unwrap();
    std::fs::copy(certs.join("localhost.pem"), certs.join("site-router.pem")).unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .unwrap()
        .port();
    let endpoint = format!("tls/localhost:{port}");
    let router_config = adapted(
        "deploy/zenoh/acl/site-router-acl.json5",
        &certs,
        &endpoint,
        "router",
        dir.path(),
    );
    let _router = Child::spawn_program(&router(), &["-c", router_config.to_str().unwrap()], None);
    wait_for(Duration::from_secs(20), || {
        std::net::TcpStream::connect(("127.0.0.1", port)).ok()
    })
    .await
    .expect("the router listens");
    let client = |name: &str| {
        adapted(
            "deploy/zenoh/tls/client-tls.json5",
            &certs,
            &endpoint,
            name,
            dir.path(),
        )
    };
    let worker = open_as(&client("inference-w1")).await;
    let cell = open_as(&client("cell-c1")).await;
    let gateway = open_as(&client("gateway-1")).await;

    // What arrives where.
    let heard = Arc::new(Mutex::new(Vec::<String>::new()));
    let subscribe = |session: &Session, key: &'static str, who: &'static str| {
        let heard = heard.clone();
        let session = session.clone();
        async move {
            session
                .declare_subscriber(key)
                .callback(move |s| {
                    let from = s.payload().to_bytes().first().copied().unwrap_or(0);
                    heard.lock().unwrap().push(format!(
                        "{who} got {} from {}",
                        s.key_expr(),
                        SENDERS[usize::from(from).min(3)]
                    ));
                })
                .await
                .unwrap()
        }
    };
    let _a = subscribe(&cell, "pour/v1/site-a/c1/cmd", "cell").await;
    let _b = subscribe(&worker, "pour/v1/site-a/**", "worker").await;
    let _c = subscribe(&gateway, "pour/v1/site-a/**", "gateway").await;
    tokio::time::sleep(Duration::from_millis(500)).await;

    let put = |s: &Session, key: &'static str, from: u8| {
        let s = s.clone();
        async move { s.put(key, vec![from]).await }
    };
    // Allowed: the worker commands c1; c1 publishes its audio. Denied (the
    // router drops them; the put itself succeeds locally): the gateway and
    // the cell command the robot, the cell publishes another cell's audio,
    // the gateway publishes anything.
    // A cell that declares a worker's token (to take cells it will not
    // serve), and a peer without a certificate: neither reaches anyone.
    let tokens = Arc::new(Mutex::new(Vec::<String>::new()));
    let t = tokens.clone();
    let _tokens = worker
        .liveliness()
        .declare_subscriber("pour/v1/site-a/_inference/workers/*")
        .callback(move |s| t.lock().unwrap().push(s.key_expr().to_string()))
        .await
        .unwrap();
    let _spoof = cell
        .liveliness()
        .declare_token("pour/v1/site-a/_inference/workers/spoofed")
        .await
        .unwrap();
    let stranger = adapted(
        "deploy/zenoh/tls/client-tls.json5",
        &certs,
        &endpoint,
        "stranger",
        dir.path(),
    );
    // Its certificate is from another CA (what a stranger can make).
    let foreign = dir.path().join("foreign");
    let made = std::process::Command::new("bash")
        .arg(repo().join("deploy/zenoh/tls/make-certs.sh"))
        .arg(&foreign)
        .arg("stranger")
        .output()
        .expect("bash runs make-certs.sh");
    assert!(made.status.success());
    let stranger = std::fs::read_to_string(&stranger).unwrap().replace(
        &format!("{}/stranger.", certs.display()),
        &format!("{}/stranger.", foreign.display()),
    );
    let stranger_path = dir.path().join("stranger-foreign.json5");
    std::fs::write(&stranger_path, stranger).unwrap();
    let stranger = pour_zenoh::open(&ZenohArgs {
        config: Some(stranger_path),
        ..ZenohArgs::default()
    })
    .await;
    assert!(
        stranger.is_err(),
        "a peer with another CA's certificate connected"
    );
    // Puts are best effort and a busy machine (CI) once lost one: every
    // put, allowed or denied alike, is repeated each round until all the
    // allowed ones have been heard (at most five rounds).
    let allowed = [
        "cell got pour/v1/site-a/c1/cmd from worker",
        "worker got pour/v1/site-a/c1/audio from cell",
        "gateway got pour/v1/site-a/c1/audio from cell",
        "worker got pour/v1/site-a/c1/robot from cell",
    ];
    let mut got = Vec::new();
    for _round in 0..5 {
        for (s, key, from) in [
            (&worker, "pour/v1/site-a/c1/cmd", 1),
            (&cell, "pour/v1/site-a/c1/audio", 2),
            (&cell, "pour/v1/site-a/c1/robot", 2),
            (&gateway, "pour/v1/site-a/c1/cmd", 3),
            (&cell, "pour/v1/site-a/c1/cmd", 2),
            (&cell, "pour/v1/site-a/c2/audio", 2),
            (&gateway, "pour/v1/site-a/c1/audio", 3),
        ] {
            put(s, key, from).await.unwrap();
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
        got = heard.lock().unwrap().clone();
        got.sort();
        got.dedup();
        if allowed.iter().all(|a| got.iter().any(|g| g == a)) {
            break;
        }
    }
    println!("{got:#?}");
    for a in allowed {
        assert!(got.iter().any(|g| g == a), "not heard: {a}; heard {got:?}");
    }
    let spoofed = tokens.lock().unwrap().clone();
    assert!(
        spoofed.is_empty(),
        "a cell's worker token reached a worker: {spoofed:?}"
    );
    // Nothing the gateway sent reached anyone else, nor did the cell's
    // command or its publication on another cell's key. (A session also
    // hears its own puts locally, without the router: those are skipped.)
    let leaked: Vec<&String> = got
        .iter()
        .filter(|g| {
            let (who, rest) = g.split_once(" got ").unwrap();
            let from = rest.rsplit(" from ").next().unwrap();
            from != who
                && (from == "gateway"
                    || rest.contains("c2/audio")
                    || (from == "cell" && rest.contains("/cmd")))
        })
        .collect();
    assert!(leaked.is_empty(), "the ACL let through: {leaked:?}");
}
