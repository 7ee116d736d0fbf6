//! Command authentication: the MAC an inference worker puts on every
//! [`PourCommand`] and a robot bridge checks, with the cell's command key.
//!
//! The MAC is HMAC-SHA256 over `"pour/v1/cmd" 0x00 "{site}/{cell}" 0x00`
//! followed by the command encoded without its `mac` field. Naming the cell
//! keeps a command for one cell from moving another that shares its key; the
//! bridge's per-issuer sequence and the deadline keep a recorded command from
//! being played again. Pure: reading a key file is the shells' business
//! (`pour_zenoh::keyfile`).

use std::collections::HashMap;
use std::fmt;

use prost::Message;
use ring::hmac;

use crate::keys::CellId;
use crate::v1::PourCommand;

/// Bytes of a command key.
pub const KEY_LEN: usize = 32;

const DOMAIN: &[u8] = b"pour/v1/cmd";

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AuthError {
    #[error("the command carries no mac")]
    NoMac,
    #[error("the command's mac does not match the cell's key")]
    BadMac,
    #[error("a command key is {KEY_LEN} bytes as 64 hex digits, not {0}")]
    BadKey(String),
    #[error("key file line {line}: {why}")]
    Line { line: usize, why: String },
    #[error("the operating system gave no random bytes for a key")]
    NoRandom,
}

/// One cell's secret. Its `Debug` does not print it.
#[derive(Clone)]
pub struct CommandKey {
    mac: std::sync::Arc<hmac::Key>,
    hex: String,
}

impl fmt::Debug for CommandKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("CommandKey(..)")
    }
}

impl CommandKey {
    pub fn from_bytes(bytes: &[u8; KEY_LEN]) -> Self {
        Self {
            mac: std::sync::Arc::new(hmac::Key::new(hmac::HMAC_SHA256, bytes)),
            hex: bytes.iter().map(|b| format!("{b:02x}")).collect(),
        }
    }

    /// From 64 hex digits.
    pub fn from_hex(text: &str) -> Result<Self, AuthError> {
        let bad = || AuthError::BadKey(format!("{} characters", text.len()));
        if text.len() != 2 * KEY_LEN || !text.is_ascii() {
            return Err(bad());
        }
        let mut bytes = [0u8; KEY_LEN];
        for (i, b) in bytes.iter_mut().enumerate() {
            *b = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).map_err(|_| bad())?;
        }
        Ok(Self::from_bytes(&bytes))
    }

    /// A fresh random key from the operating system.
    pub fn generate() -> Result<Self, AuthError> {
        let mut bytes = [0u8; KEY_LEN];
        ring::rand::SecureRandom::fill(&ring::rand::SystemRandom::new(), &mut bytes)
            .map_err(|_| AuthError::NoRandom)?;
        Ok(Self::from_bytes(&bytes))
    }

    /// The key as 64 hex digits, as a key file holds it.
    pub fn to_hex(&self) -> &str {
        &self.hex
    }
}

fn signed_bytes(cmd: &PourCommand, cell: &CellId) -> Vec<u8> {
    let cell = cell.to_string();
    let mut bytes = Vec::with_capacity(DOMAIN.len() + cell.len() + 2 + cmd.encoded_len());
    bytes.extend_from_slice(DOMAIN);
    bytes.push(0);
    bytes.extend_from_slice(cell.as_bytes());
    bytes.push(0);
    if cmd.mac.is_empty() {
        bytes.extend(cmd.encode_to_vec());
    } else {
        let unsigned = PourCommand {
            mac: Vec::new(),
            ..cmd.clone()
        };
        bytes.extend(unsigned.encode_to_vec());
    }
    bytes
}

/// Puts the MAC of `cell`'s `key` on `cmd` (replacing any).
pub fn sign(cmd: &mut PourCommand, cell: &CellId, key: &CommandKey) {
    cmd.mac.clear();
    let tag = hmac::sign(&key.mac, &signed_bytes(cmd, cell));
    cmd.mac = tag.as_ref().to_vec();
}

/// Checks `cmd`'s MAC against `cell`'s `key` (in constant time).
pub fn verify(cmd: &PourCommand, cell: &CellId, key: &CommandKey) -> Result<(), AuthError> {
    if cmd.mac.is_empty() {
        return Err(AuthError::NoMac);
    }
    hmac::verify(&key.mac, &signed_bytes(cmd, cell), &cmd.mac).map_err(|_| AuthError::BadMac)
}

/// The command keys of a site by cell: the workers hold every cell's, a
/// robot bridge its own. As text, one `{site}/{cell} {64 hex digits}` per
/// line; `#` starts a comment.
#[derive(Debug, Clone, Default)]
pub struct Keyring {
    keys: HashMap<CellId, CommandKey>,
}

impl Keyring {
    pub fn parse(text: &str) -> Result<Self, AuthError> {
        let mut ring = Self::default();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let err = |why: String| AuthError::Line { line: i + 1, why };
            let (cell, hex) = line
                .split_once(char::is_whitespace)
                .ok_or_else(|| err("expected `{site}/{cell} {key}`".into()))?;
            let (site, name) = cell
                .split_once('/')
                .ok_or_else(|| err(format!("{cell:?} is not `{{site}}/{{cell}}`")))?;
            let id = CellId::new(site, name).map_err(|e| err(e.to_string()))?;
            let key = CommandKey::from_hex(hex.trim()).map_err(|e| err(e.to_string()))?;
            if ring.keys.insert(id, key).is_some() {
                return Err(err(format!("{cell} has a key already")));
            }
        }
        Ok(ring)
    }

    /// The key file's text (what [`Self::parse`] reads back).
    pub fn to_text(&self) -> String {
        let mut cells: Vec<_> = self.keys.iter().collect();
        cells.sort_by(|a, b| a.0.cmp(b.0));
        cells
            .into_iter()
            .map(|(cell, key)| format!("{cell} {}\n", key.to_hex()))
            .collect()
    }

    pub fn insert(&mut self, cell: CellId, key: CommandKey) {
        self.keys.insert(cell, key);
    }

    pub fn get(&self, cell: &CellId) -> Option<&CommandKey> {
        self.keys.get(cell)
    }

    pub fn len(&self) -> usize {
        self.keys.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::v1::CommandKind;

    fn cell(name: &str) -> CellId {
        CellId::new("lab", name).unwrap()
    }

    fn start() -> PourCommand {
        PourCommand {
            kind: CommandKind::Start as i32,
            pour_id: 3,
            issued_time_ns: 1_000,
            deadline_ns: 251_000,
            sequence: 7,
            issuer: "w0".into(),
            mac: Vec::new(),
        }
    }

    #[test]
    fn a_signed_command_verifies_and_any_change_breaks_it() {
        let key = CommandKey::generate().unwrap();
        let mut cmd = start();
        sign(&mut cmd, &cell("c1"), &key);
        assert_eq!(cmd.mac.len(), 32);
        assert_eq!(verify(&cmd, &cell("c1"), &key), Ok(()));
        // Another cell, another key, a changed field, no mac: refused.
        assert_eq!(verify(&cmd, &cell("c2"), &key), Err(AuthError::BadMac));
        let other = CommandKey::generate().unwrap();
        assert_eq!(verify(&cmd, &cell("c1"), &other), Err(AuthError::BadMac));
        let mut later = cmd.clone();
        later.deadline_ns += 1;
        assert_eq!(verify(&later, &cell("c1"), &key), Err(AuthError::BadMac));
        let mut bare = cmd.clone();
        bare.mac.clear();
        assert_eq!(verify(&bare, &cell("c1"), &key), Err(AuthError::NoMac));
        // Signing again gives the same mac: it covers the fields, not itself.
        let mut again = cmd.clone();
        sign(&mut again, &cell("c1"), &key);
        assert_eq!(again.mac, cmd.mac);
    }

    #[test]
    fn the_mac_matches_an_independent_hmac_of_the_documented_bytes() {
        // What a client in another language computes from the module's doc.
        let key = CommandKey::from_bytes(&[0x0b; KEY_LEN]);
        let mut cmd = start();
        sign(&mut cmd, &cell("c1"), &key);
        let mut data = b"pour/v1/cmd\0lab/c1\0".to_vec();
        data.extend(start().encode_to_vec());
        let expected = hmac::sign(&hmac::Key::new(hmac::HMAC_SHA256, &[0x0b; 32]), &data);
        assert_eq!(cmd.mac, expected.as_ref());
    }

    #[test]
    fn a_key_file_round_trips_and_bad_lines_say_where() {
        let mut ring = Keyring::default();
        ring.insert(cell("c1"), CommandKey::generate().unwrap());
        ring.insert(cell("c2"), CommandKey::generate().unwrap());
        let text = format!("# site lab\n\n{}", ring.to_text());
        let back = Keyring::parse(&text).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back.to_text(), ring.to_text());
        let zeros = "0".repeat(64);
        for line in [
            "lab/c1".to_owned(),
            "lab/c1 00ff".to_owned(),
            format!("c1 {zeros}"),
            format!("lab/c* {zeros}"),
        ] {
            let err = Keyring::parse(&format!("# ok\n{line}")).unwrap_err();
            assert!(
                matches!(err, AuthError::Line { line: 2, .. }),
                "{line}: {err}"
            );
        }
        let twice = format!(
            "{0}{0}",
            ring.to_text().lines().next().unwrap().to_owned() + "\n"
        );
        assert!(Keyring::parse(&twice).is_err());
        assert!(!format!("{:?}", ring).contains(ring.get(&cell("c1")).unwrap().to_hex()));
    }
}
