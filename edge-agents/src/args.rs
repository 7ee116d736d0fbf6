//! Flags every agent shares: the Zenoh options of every binary of the
//! product, and the site the agent's cells belong to.

use std::path::PathBuf;

use pour_proto::auth::{CommandKey, Keyring};
use pour_proto::keys::{CellId, IdKind, KeyError, validate_id};
use pour_zenoh::ZenohArgs;

/// Zenoh options plus the site.
#[derive(clap::Args, Debug, Clone)]
pub struct SiteArgs {
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// Site id: the second chunk of every key (`pour/v1/{site}/...`).
    #[arg(long, default_value = "lab")]
    pub site: String,
}

impl SiteArgs {
    /// The cell `cell` of this site, validated (no `/`, `*`, `$`, ...).
    pub fn cell(&self, cell: &str) -> Result<CellId, KeyError> {
        CellId::new(&self.site, cell)
    }

    pub fn validate(&self) -> Result<(), KeyError> {
        validate_id(IdKind::Site, &self.site)
    }
}

/// The flags of `pour-edge keygen`.
#[derive(clap::Args, Debug)]
pub struct KeygenArgs {
    /// Site id of the cells.
    #[arg(long, default_value = "lab")]
    pub site: String,
    /// Cell ids, comma-separated.
    #[arg(long, value_delimiter = ',', required = true)]
    pub cells: Vec<String>,
    /// The key file to create (mode 0600; an existing file is never replaced).
    #[arg(long)]
    pub out: PathBuf,
}

impl KeygenArgs {
    /// `pour-edge keygen`: a fresh random key per cell. The inference
    /// workers take the whole file; each robot host needs only its cell's line.
    pub fn execute(self) -> anyhow::Result<()> {
        let mut ring = Keyring::default();
        for cell in &self.cells {
            ring.insert(CellId::new(&self.site, cell)?, CommandKey::generate()?);
        }
        pour_zenoh::keyfile::create(&self.out, &ring)?;
        println!("{} command keys in {}", ring.len(), self.out.display());
        Ok(())
    }
}

/// Cell ids `{prefix}-0000`, `{prefix}-0001`, ... for agents that run many cells.
pub fn numbered_cells(site: &str, prefix: &str, n: usize) -> Result<Vec<CellId>, KeyError> {
    (0..n)
        .map(|i| CellId::new(site, &format!("{prefix}-{i:04}")))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbered_cells_are_valid_and_distinct() {
        let cells = numbered_cells("lab", "load", 3).unwrap();
        assert_eq!(cells[2].to_string(), "lab/load-0002");
        assert!(numbered_cells("lab", "a*b", 1).is_err());
    }
}
