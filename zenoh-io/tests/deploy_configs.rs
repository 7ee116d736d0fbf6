//! Every Zenoh configuration under deploy/ is one Zenoh 1.10 accepts: a
//! typo in a key, a wrong ACL message name or a bad endpoint fails here, not
//! on the site's router at start-up.

use pour_zenoh::zenoh::Config;

#[test]
fn every_deploy_config_parses() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/zenoh");
    let mut files = Vec::new();
    for dir in ["", "tls", "acl", "wire"] {
        for entry in std::fs::read_dir(format!("{root}/{dir}")).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "json5") {
                files.push(path);
            }
        }
    }
    assert!(files.len() >= 6, "{files:?}");
    for path in &files {
        if let Err(e) = Config::from_file(path) {
            panic!("{}: {e}", path.display());
        }
    }
}
