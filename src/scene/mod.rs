//! The scene the robot's tracker sees, below the networks: tracked
//! detections with their agent class ([`Detection`], [`TimedDetection`]),
//! the feature [`Profile`] of the tracks, the robot's crossing
//! [`Corridor`], the observation [`window`] and the streaming [`tracker`]
//! that fills it.
//!
//! This layer knows nothing of files or networks: it uses only
//! [`crate::error`] and std; `io` reads files into it and `nets` reads
//! windows out of it (`docs/contract.md#window`).
#![forbid(unsafe_code)]

pub mod tracker;
pub mod window;

use std::fmt;

use crate::error::{Error, Result};

/// What kind of agent a track is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum AgentClass {
    /// A person on foot.
    Pedestrian,
    /// A person on a bicycle.
    Cyclist,
    /// A car or other motor vehicle.
    Car,
    /// Anything else.
    Other,
}

impl AgentClass {
    /// Every class, in declaration order.
    pub const ALL: [AgentClass; 4] = [
        AgentClass::Pedestrian,
        AgentClass::Cyclist,
        AgentClass::Car,
        AgentClass::Other,
    ];

    /// Parses a class label, ignoring case and surrounding whitespace:
    /// `pedestrian`/`ped`/`person`, `cyclist`/`bicycle`/`bike`,
    /// `car`/`vehicle`/`veh`; any other non-empty label is
    /// [`AgentClass::Other`]. `None` for an empty label.
    pub fn parse(label: &str) -> Option<AgentClass> {
        let label = label.trim().to_ascii_lowercase();
        Some(match label.as_str() {
            "" => return None,
            "pedestrian" | "ped" | "person" => AgentClass::Pedestrian,
            "cyclist" | "bicycle" | "bike" => AgentClass::Cyclist,
            "car" | "vehicle" | "veh" => AgentClass::Car,
            _ => AgentClass::Other,
        })
    }

    /// Lower-case display name; [`AgentClass::parse`] maps it back.
    pub fn name(self) -> &'static str {
        match self {
            AgentClass::Pedestrian => "pedestrian",
            AgentClass::Cyclist => "cyclist",
            AgentClass::Car => "car",
            AgentClass::Other => "other",
        }
    }

    /// The display names of [`AgentClass::ALL`], in the same order.
    pub fn names() -> [&'static str; 4] {
        Self::ALL.map(Self::name)
    }

    /// The class's integer code, its index in [`AgentClass::ALL`]: 0
    /// pedestrian, 1 cyclist, 2 car, 3 other (the C API's `class_code`,
    /// Python's `classes`).
    pub fn code(self) -> u32 {
        self as u32
    }

    /// The class of an integer code ([`AgentClass::code`]); any other code
    /// is an [`Error::Invalid`] (what: `"class code"`) naming it.
    pub fn from_code(code: u32) -> Result<AgentClass> {
        usize::try_from(code)
            .ok()
            .and_then(|i| Self::ALL.get(i).copied())
            .ok_or_else(|| {
                Error::invalid(
                    "class code",
                    format!("{code} is not a class code: 0 pedestrian, 1 cyclist, 2 car, 3 other"),
                )
            })
    }
}

impl fmt::Display for AgentClass {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One detection of one tracked agent, in the caller's frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    /// Tracker id; one agent per id, at most once per frame.
    pub track_id: u64,
    /// Kind of agent.
    pub class: AgentClass,
    /// Position x, metres.
    pub x: f32,
    /// Position y, metres.
    pub y: f32,
    /// Speed, m/s, if measured; derived from positions when `None`.
    pub v: Option<f32>,
    /// Heading in radians, if known; derived from positions when `None`.
    pub yaw: Option<f32>,
}

/// The crossing corridor: a rectangle in the robot's frame (metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Corridor {
    /// Lower x bound.
    pub x_min: f32,
    /// Upper x bound.
    pub x_max: f32,
    /// Lower y bound.
    pub y_min: f32,
    /// Upper y bound.
    pub y_max: f32,
}

impl Corridor {
    /// Whether `(x, y)` is inside (bounds included).
    pub fn contains(&self, x: f32, y: f32) -> bool {
        (self.x_min..=self.x_max).contains(&x) && (self.y_min..=self.y_max).contains(&y)
    }
}

impl Default for Corridor {
    /// A 2 m wide strip straight ahead (+x), 12 m long: one street.
    fn default() -> Self {
        Corridor {
            x_min: 0.0,
            x_max: 12.0,
            y_min: -1.0,
            y_max: 1.0,
        }
    }
}

/// A [`Detection`] with the time it was made: a row of a track file, an
/// input of [`window::WindowBuilder`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimedDetection {
    /// Time of the detection, seconds.
    pub t: f64,
    /// What was detected then.
    pub detection: Detection,
}

/// Feature profile of the agents' tracks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Profile {
    /// (x, y), as in ETH/UCY.
    Xy,
    /// (x, y, v, qw, qz), as in FSC and L-CAS.
    Pose,
}

impl Profile {
    /// Every profile, in the order of the config names.
    pub const ALL: [Profile; 2] = [Profile::Xy, Profile::Pose];

    /// Features per agent and frame, F: 2 or 5.
    pub fn features(self) -> usize {
        match self {
            Profile::Xy => 2,
            Profile::Pose => 5,
        }
    }

    /// Head outputs per agent and step, P: 6 or 10.
    pub fn head_params(self) -> usize {
        match self {
            Profile::Xy => 6,
            Profile::Pose => 10,
        }
    }

    /// Dimensions of the predicted mean and sigma: 2 (x, y) or 3 (x, y, v).
    pub fn mean_dims(self) -> usize {
        match self {
            Profile::Xy => 2,
            Profile::Pose => 3,
        }
    }

    /// The config name: `"xy"` or `"pose"`.
    pub fn name(self) -> &'static str {
        match self {
            Profile::Xy => "xy",
            Profile::Pose => "pose",
        }
    }

    /// The profile of a config name.
    pub fn from_name(name: &str) -> Option<Profile> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }
}
