//! Which instruction set the kernels run on, chosen once at run time.
//!
//! The binary is built for the baseline target; AVX2+FMA and AVX-512F code is
//! compiled behind `#[target_feature]` and selected here after CPU detection.
//! `STREETCROSS_ISA=scalar|avx2|avx512` forces a path (tests and benches use it
//! to cover every path the machine has); forcing one the CPU lacks is an error,
//! never a silent fallback.

use crate::error::{Error, Result};

/// A kernel path. Weights are packed for one path at load time, so a loaded
/// network records the path it was packed for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Isa {
    /// Portable code, one lane; builds for any target and is always available.
    Scalar,
    /// x86-64 AVX2 with FMA, 8 lanes.
    Avx2,
    /// x86-64 AVX-512F, 16 lanes.
    Avx512,
    // A `Neon` path for aarch64 robot computers slots in here: an `Isa`
    // variant, a `Simd` impl in `simd.rs`, and one arm in each dispatch match.
}

/// Environment variable that forces a kernel path.
pub const ISA_ENV: &str = "STREETCROSS_ISA";

impl Isa {
    /// Every path this crate knows, fastest last.
    pub const ALL: [Isa; 3] = [Isa::Scalar, Isa::Avx2, Isa::Avx512];

    /// Short lower-case name, as accepted by [`Isa::from_name`].
    pub fn name(self) -> &'static str {
        match self {
            Isa::Scalar => "scalar",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }

    /// Parses `scalar`, `avx2` or `avx512`.
    pub fn from_name(name: &str) -> Result<Isa> {
        Isa::ALL
            .into_iter()
            .find(|isa| isa.name() == name.trim().to_ascii_lowercase())
            .ok_or_else(|| Error::Unsupported {
                what: format!("kernel path {name:?}: expected one of scalar, avx2, avx512"),
            })
    }

    /// Whether this CPU can run the path.
    pub fn is_available(self) -> bool {
        match self {
            Isa::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            Isa::Avx2 | Isa::Avx512 => false,
        }
    }

    /// The paths this CPU can run, scalar first.
    pub fn available() -> Vec<Isa> {
        Isa::ALL.into_iter().filter(|i| i.is_available()).collect()
    }

    /// The fastest path this CPU can run.
    pub fn detect() -> Isa {
        Isa::ALL
            .into_iter()
            .rev()
            .find(|i| i.is_available())
            .unwrap_or(Isa::Scalar)
    }

    /// The path to use: `STREETCROSS_ISA` when set, otherwise [`Isa::detect`].
    pub fn selected() -> Result<Isa> {
        match std::env::var(ISA_ENV) {
            Ok(name) if !name.trim().is_empty() => Isa::from_name(&name)?.require(),
            _ => Ok(Isa::detect()),
        }
    }

    /// `Ok(self)` if the CPU can run it, else an error that says so.
    pub fn require(self) -> Result<Isa> {
        if self.is_available() {
            Ok(self)
        } else {
            Err(Error::Unsupported {
                what: format!("kernel path {} is not supported by this CPU", self.name()),
            })
        }
    }
}

impl std::fmt::Display for Isa {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
