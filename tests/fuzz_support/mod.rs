//! Hostile-input harness shared by `tests/fuzz.rs` (a CI-sized proptest run) and
//! `benches/fuzz.rs` (10^6 inputs per surface). Each surface module has a proptest strategy for
//! its inputs and a `check` that returns a [`Violation`] when a property fails; a panic inside
//! the product is caught by the caller (proptest, or `catch_unwind` in the bench).
#![allow(dead_code)]

pub mod config;
pub mod estimates;
pub mod frames;
pub mod machines;
pub mod wpl;

/// What kind of property failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A stated property (error names the field, round trip, range, frame found, ...).
    Property,
    /// A state machine reported success that the vehicle model contradicts.
    FalseSuccess,
    /// The step bound was hit, or a silent vehicle was not given up on in time.
    Hang,
}

/// A failed property, with enough detail to reproduce it by hand.
#[derive(Debug, Clone)]
pub struct Violation {
    pub kind: Kind,
    pub detail: String,
}

impl Violation {
    pub fn property(detail: impl Into<String>) -> Self {
        Self {
            kind: Kind::Property,
            detail: detail.into(),
        }
    }
}

impl std::fmt::Display for Violation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}: {}", self.kind, self.detail)
    }
}

/// A small deterministic generator for decisions inside one simulated run (splitmix64).
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n
    }
    /// True with probability `percent` / 100.
    pub fn percent(&mut self, percent: u8) -> bool {
        self.below(100) < u64::from(percent)
    }
}

/// f32/f64 equality that treats NaN as equal to NaN (bit-exact otherwise, but 0 == -0).
pub fn same_f32(a: f32, b: f32) -> bool {
    (a.is_nan() && b.is_nan()) || a == b
}
