//! A small mutation fuzzer for the fuzz tests: deterministic (seeded), so a
//! failure is replayed by its seed, and bounded by a count, so a test stops by
//! itself. Mutations are what a broken or hostile sender produces: flipped
//! bits, bytes set to 0x00/0xff/0x80, chunks cut, duplicated or inserted,
//! varints made huge, and splices of two valid messages.

/// xorshift64*: enough for picking mutations.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed.max(1))
    }

    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next_u64() % n as u64) as usize
        }
    }
}

/// Mutates valid payloads from `corpus`.
#[derive(Debug)]
pub struct Mutator<'a> {
    corpus: &'a [Vec<u8>],
    rng: Rng,
}

impl<'a> Mutator<'a> {
    pub fn new(corpus: &'a [Vec<u8>], seed: u64) -> Self {
        assert!(!corpus.is_empty(), "a corpus to mutate");
        Self {
            corpus,
            rng: Rng::new(seed),
        }
    }

    /// One mutated payload: 1-4 mutations of a corpus entry.
    pub fn payload(&mut self) -> Vec<u8> {
        let mut m = self.corpus[self.rng.below(self.corpus.len())].clone();
        for _ in 0..1 + self.rng.below(4) {
            self.mutate(&mut m);
        }
        m
    }

    fn mutate(&mut self, m: &mut Vec<u8>) {
        let at = self.rng.below(m.len().max(1));
        match self.rng.below(8) {
            0 if !m.is_empty() => m[at] ^= 1 << self.rng.below(8),
            1 if !m.is_empty() => m[at] = [0x00, 0xff, 0x80, 0x7f][self.rng.below(4)],
            2 => m.truncate(at),
            3 if !m.is_empty() => {
                let end = (at + 1 + self.rng.below(16)).min(m.len());
                let chunk = m[at..end].to_vec();
                m.splice(at..at, chunk);
            }
            4 => {
                let n = 1 + self.rng.below(8);
                let bytes: Vec<u8> = (0..n).map(|_| self.rng.next_u64() as u8).collect();
                m.splice(at.min(m.len())..at.min(m.len()), bytes);
            }
            // A varint of ten 0xff bytes: the largest a decoder meets.
            5 => {
                m.splice(
                    at.min(m.len())..at.min(m.len()),
                    [0xff; 9].into_iter().chain([0x01]),
                );
            }
            6 => {
                let other = &self.corpus[self.rng.below(self.corpus.len())];
                let cut = self.rng.below(other.len().max(1));
                m.truncate(at);
                m.extend_from_slice(&other[cut..]);
            }
            _ if !m.is_empty() => {
                let end = (at + 1 + self.rng.below(8)).min(m.len());
                m.drain(at..end);
            }
            _ => m.push(self.rng.next_u64() as u8),
        }
    }
}

/// This process's resident memory, KiB (Linux).
pub fn rss_kib() -> u64 {
    rss_kib_of("self")
}

/// Resident memory of process `pid` ("self": this one), KiB (Linux).
pub fn rss_kib_of(pid: &str) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        })
        .unwrap_or(0)
}
