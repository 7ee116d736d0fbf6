//! Flags every agent shares: the Zenoh options of every binary of the
//! product, and the site the agent's cells belong to.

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
