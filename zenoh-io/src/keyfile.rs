//! Command key files (`pour_proto::auth::Keyring` as text): read only when
//! nobody but their owner can read them, written so that nobody else can.

use std::io::Write;
use std::path::{Path, PathBuf};

use pour_proto::auth::{AuthError, Keyring};

#[derive(Debug, thiserror::Error)]
pub enum KeyFileError {
    #[error("command keys {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "command keys {path} can be read by others (mode {mode:o}); `chmod 600 {path}` and keep it secret"
    )]
    Open { path: PathBuf, mode: u32 },
    #[error("command keys {path}: {source}")]
    Parse { path: PathBuf, source: AuthError },
    #[error("command keys {path} hold no key")]
    Empty { path: PathBuf },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> KeyFileError + '_ {
    move |source| KeyFileError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Whose pour commands count: the cells' keys, unless told otherwise. The
/// inference service signs with them, a robot bridge checks them.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct CommandKeyArgs {
    /// The cells' command keys (`{site}/{cell} {hex}` lines, mode 0600, from
    /// `pour-edge keygen`): only commands with the cell's MAC move its robot.
    #[arg(long, value_name = "FILE")]
    pub command_keys: Option<PathBuf>,
    /// Unauthenticated commands: a laptop lab only, never robot cells that
    /// anyone else's computer can reach.
    #[arg(long, conflicts_with = "command_keys")]
    pub insecure_lab: bool,
}

impl CommandKeyArgs {
    /// The keys by cell, or `None` when `--insecure-lab` was chosen.
    pub fn keyring(&self) -> anyhow::Result<Option<Keyring>> {
        match (&self.command_keys, self.insecure_lab) {
            (Some(path), _) => Ok(Some(load(path)?)),
            (None, true) => {
                tracing::warn!("--insecure-lab: pour commands go without authentication");
                Ok(None)
            }
            (None, false) => anyhow::bail!(
                "pour commands need --command-keys FILE (write one with `pour-edge keygen`), \
                 or --insecure-lab on a laptop"
            ),
        }
    }
}

/// Reads a key file; refuses one that its group or others may read or write.
pub fn load(path: &Path) -> Result<Keyring, KeyFileError> {
    let meta = std::fs::metadata(path).map_err(io(path))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(KeyFileError::Open {
                path: path.to_owned(),
                mode,
            });
        }
    }
    let _ = meta;
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let ring = Keyring::parse(&text).map_err(|source| KeyFileError::Parse {
        path: path.to_owned(),
        source,
    })?;
    if ring.is_empty() {
        return Err(KeyFileError::Empty {
            path: path.to_owned(),
        });
    }
    Ok(ring)
}

/// Writes `ring` to a new file of mode 0600; an existing file is kept.
pub fn create(path: &Path, ring: &Keyring) -> Result<(), KeyFileError> {
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(0o600);
    }
    let mut file = options.open(path).map_err(io(path))?;
    file.write_all(ring.to_text().as_bytes())
        .and_then(|()| file.sync_all())
        .map_err(io(path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use pour_proto::auth::CommandKey;
    use pour_proto::keys::CellId;

    #[test]
    fn a_key_file_is_created_private_and_an_open_one_is_refused() {
        let dir = std::env::temp_dir().join(format!("pour-keyfile-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("commands.keys");
        let _ = std::fs::remove_file(&path);
        let mut ring = Keyring::default();
        ring.insert(
            CellId::new("lab", "c1").unwrap(),
            CommandKey::generate().unwrap(),
        );
        create(&path, &ring).unwrap();
        assert_eq!(load(&path).unwrap().to_text(), ring.to_text());
        // Never overwritten.
        assert!(matches!(create(&path, &ring), Err(KeyFileError::Io { .. })));
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
            let err = load(&path).unwrap_err();
            assert!(err.to_string().contains("chmod 600"), "{err}");
        }
        assert!(matches!(
            load(&dir.join("missing.keys")),
            Err(KeyFileError::Io { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
