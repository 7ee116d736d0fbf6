//! Serial bench scales, sans-IO: bytes become lines (whatever the line
//! endings, however the bytes are split), lines become readings through a
//! configurable format. Vendors differ ("ST,GS,+  123.4 g", "  123.4g S",
//! "N     +0.1234 kg"), so the format names its tokens instead of fixing a
//! layout: the first number is the mass, the letters after it its unit.

/// How a scale writes its lines.
#[derive(Debug, Clone, PartialEq)]
pub struct ScaleFormat {
    /// Marks a stable reading (e.g. "ST").
    pub stable_token: String,
    /// Marks a reading in motion (e.g. "US").
    pub unstable_token: String,
    /// Marks a net (tared) reading (e.g. "NT").
    pub net_token: String,
    /// Stability assumed when neither token appears.
    pub stable_by_default: bool,
    /// Unit assumed when the line has none.
    pub default_unit: String,
}

impl Default for ScaleFormat {
    fn default() -> Self {
        Self {
            stable_token: "ST".into(),
            unstable_token: "US".into(),
            net_token: "NT".into(),
            stable_by_default: false,
            default_unit: "g".into(),
        }
    }
}

/// One parsed line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    pub mass_g: f64,
    pub stable: bool,
    pub net: bool,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LineError {
    #[error("empty line")]
    Empty,
    #[error("line is not printable ASCII")]
    NotText,
    #[error("no number in {0:?}")]
    NoNumber(String),
    #[error("unknown unit {unit:?} in {line:?}")]
    Unit { unit: String, line: String },
    #[error("line longer than {0} bytes without an end")]
    Overlong(usize),
}

fn grams_per(unit: &str) -> Option<f64> {
    Some(match unit.to_ascii_lowercase().as_str() {
        "g" => 1.0,
        "kg" => 1000.0,
        "mg" => 0.001,
        "oz" => 28.349_523_125,
        "lb" => 453.592_37,
        _ => return None,
    })
}

/// Parses one line (without its line ending).
pub fn parse_line(line: &str, fmt: &ScaleFormat) -> Result<Reading, LineError> {
    let line = line.trim();
    if line.is_empty() {
        return Err(LineError::Empty);
    }
    if !line
        .bytes()
        .all(|b| (0x20..0x7f).contains(&b) || b == b'\t')
    {
        return Err(LineError::NotText);
    }
    let b = line.as_bytes();
    // The first digit, with a sign (and spaces between) before it.
    let first = b
        .iter()
        .position(u8::is_ascii_digit)
        .ok_or_else(|| LineError::NoNumber(line.to_owned()))?;
    let mut start = first;
    while start > 0 && b[start - 1] == b' ' {
        start -= 1;
    }
    let negative = start > 0 && b[start - 1] == b'-';
    let mut end = first;
    while end < b.len() && (b[end].is_ascii_digit() || b[end] == b'.') {
        end += 1;
    }
    let value: f64 = line[first..end]
        .parse()
        .map_err(|_| LineError::NoNumber(line.to_owned()))?;
    let rest = line[end..].trim_start();
    let unit: String = rest.chars().take_while(char::is_ascii_alphabetic).collect();
    let unit = if unit.is_empty() || grams_per(&unit).is_none() && unit.len() > 2 {
        // Letters that are not a unit (a status word) mean no unit was given.
        fmt.default_unit.clone()
    } else {
        unit
    };
    let per = grams_per(&unit).ok_or_else(|| LineError::Unit {
        unit: unit.clone(),
        line: line.to_owned(),
    })?;
    let has = |t: &str| !t.is_empty() && line.split([',', ' ', '\t']).any(|w| w == t);
    let stable = if has(&fmt.stable_token) {
        true
    } else if has(&fmt.unstable_token) {
        false
    } else {
        fmt.stable_by_default
    };
    Ok(Reading {
        mass_g: if negative { -value } else { value } * per,
        stable,
        net: has(&fmt.net_token),
    })
}

/// Bytes in, complete lines out. `\r\n`, `\n` and `\r` all end a line; a
/// run of bytes with no end beyond `max` is dropped as garbage.
#[derive(Debug, Clone)]
pub struct LineAssembler {
    buf: Vec<u8>,
    max: usize,
    overlong: bool,
}

impl LineAssembler {
    pub fn new(max: usize) -> Self {
        Self {
            buf: Vec::with_capacity(max),
            max,
            overlong: false,
        }
    }

    /// Feeds bytes; calls `line` with each complete line (lossy UTF-8) or
    /// the error for one that was too long.
    pub fn push(&mut self, bytes: &[u8], mut line: impl FnMut(Result<String, LineError>)) {
        for &b in bytes {
            if b == b'\n' || b == b'\r' {
                if self.overlong {
                    line(Err(LineError::Overlong(self.max)));
                } else if !self.buf.is_empty() {
                    line(Ok(String::from_utf8_lossy(&self.buf).into_owned()));
                }
                self.buf.clear();
                self.overlong = false;
            } else if self.buf.len() < self.max {
                self.buf.push(b);
            } else {
                self.overlong = true;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vendor_lines_parse() {
        let f = ScaleFormat::default();
        let r = parse_line("ST,GS,+  123.4 g", &f).unwrap();
        assert_eq!((r.mass_g, r.stable, r.net), (123.4, true, false));
        let r = parse_line("US,NT,-   12.0 g", &f).unwrap();
        assert_eq!((r.mass_g, r.stable, r.net), (-12.0, false, true));
        let r = parse_line("ST,GS,+0.2500 kg", &f).unwrap();
        assert_eq!(r.mass_g, 250.0);
        // No unit, no status: the format's defaults.
        let r = parse_line("   87", &f).unwrap();
        assert_eq!((r.mass_g, r.stable), (87.0, false));
        assert!(matches!(
            parse_line("ST,GS,+ 1.0 zz", &f),
            Err(LineError::Unit { .. })
        ));
        assert!(matches!(
            parse_line("OL,GS", &f),
            Err(LineError::NoNumber(_))
        ));
        assert_eq!(parse_line("\u{1}\u{2}7", &f), Err(LineError::NotText));
    }

    #[test]
    fn lines_survive_any_split_and_garbage_is_bounded() {
        let mut a = LineAssembler::new(32);
        let mut lines = Vec::new();
        for chunk in [&b"ST,GS,+  1"[..], b"2.0 g\r\nUS,GS,+  13", b".0 g\n\rST"] {
            a.push(chunk, |l| lines.push(l));
        }
        assert_eq!(
            lines,
            vec![
                Ok("ST,GS,+  12.0 g".to_owned()),
                Ok("US,GS,+  13.0 g".to_owned())
            ]
        );
        lines.clear();
        a.push(&[b'x'; 100], |l| lines.push(l));
        a.push(b"\nST,GS,+ 1.0 g\n", |l| lines.push(l));
        assert_eq!(lines[0], Err(LineError::Overlong(32)));
        assert_eq!(lines[1], Ok("ST,GS,+ 1.0 g".to_owned()));
    }
}
