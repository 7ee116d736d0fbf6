//! The systemd units in deploy/systemd start the binaries with flags they
//! have: every `--flag` of each `ExecStart` appears in the `--help` of the
//! binary (and subcommand) it names, so a renamed flag cannot go unnoticed.

use std::process::Command;

use pour_e2e::{binary, repo};

/// The `ExecStart` of a unit, continuation lines joined.
fn exec_start(unit: &str) -> Option<String> {
    let joined = unit.replace("\\\n", " ");
    joined
        .lines()
        .find_map(|l| l.strip_prefix("ExecStart="))
        .map(str::to_owned)
}

#[test]
fn every_unit_uses_flags_its_binary_has() {
    let dir = repo().join("deploy/systemd");
    let mut checked = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let text = std::fs::read_to_string(&path).unwrap();
        let exec = exec_start(&text).unwrap_or_else(|| panic!("{}: no ExecStart", path.display()));
        let words: Vec<&str> = exec.split_whitespace().collect();
        let name = words[0].rsplit('/').next().unwrap();
        let program = if name == "zenohd" {
            match std::env::var_os("POUR_ZENOHD") {
                Some(p) => p.into(),
                None => continue,
            }
        } else {
            binary(name)
        };
        let sub: Vec<&str> = words
            .get(1)
            .filter(|w| !w.starts_with('-') && !w.starts_with('$'))
            .into_iter()
            .copied()
            .collect();
        let help = Command::new(&program)
            .args(&sub)
            .arg("--help")
            .output()
            .unwrap_or_else(|e| panic!("{}: {e}", program.display()));
        assert!(
            help.status.success(),
            "{} {sub:?} --help failed",
            program.display()
        );
        let help = String::from_utf8_lossy(&help.stdout);
        for flag in words.iter().filter(|w| w.starts_with("--")) {
            let flag = flag.split('=').next().unwrap();
            assert!(
                help.contains(&format!("{flag} "))
                    || help.contains(&format!("{flag}\n"))
                    || help.contains(&format!("{flag} <")),
                "{}: {name} {sub:?} has no {flag}",
                path.file_name().unwrap().to_string_lossy()
            );
        }
        checked += 1;
    }
    assert!(checked >= 8, "only {checked} units checked");
}
