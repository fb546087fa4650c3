//! The names every evaluation shares: the parts of a data set ([`Split`])
//! and the data sets with a protocol of their own ([`Dataset`]; their
//! constants are [`Dataset::protocol`] in [`crate::eval::datasets`]). A
//! leaf module, so that the protocols, the trajectory evaluator and the
//! crossing benchmarks can all name them without importing each other.

use std::fmt;

/// A data set with an evaluation protocol of [`crate::eval::datasets`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Dataset {
    /// L-CAS pedestrians (TrajNet++ conversion), `xy` profile.
    Lcas,
    /// DUT crosswalk clips, pedestrians and cars, `pose` profile.
    Dut,
}

impl Dataset {
    /// Both data sets.
    pub const ALL: [Dataset; 2] = [Dataset::Lcas, Dataset::Dut];

    /// `lcas` or `dut`.
    pub fn name(self) -> &'static str {
        match self {
            Dataset::Lcas => "lcas",
            Dataset::Dut => "dut",
        }
    }

    /// The data set called `name` ([`Dataset::name`]).
    pub fn from_name(name: &str) -> Option<Dataset> {
        Self::ALL.into_iter().find(|d| d.name() == name)
    }
}

impl fmt::Display for Dataset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A part of a data set.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Split {
    /// Training windows.
    Train,
    /// Validation windows.
    Val,
    /// Test windows.
    Test,
}

impl Split {
    /// Train, val, test.
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    /// `train`, `val` or `test`.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }

    /// The split called `name` ([`Split::name`]).
    pub fn from_name(name: &str) -> Option<Split> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}
