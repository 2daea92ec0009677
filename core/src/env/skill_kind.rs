//! The skills the workbench knows: which task a dataset, a skill file or a job is about.
use serde::{Deserialize, Serialize};

use crate::env::contract::GripperCommand;
use crate::error::{Error, Result};

/// A task: open the drawer, push the button, open the door.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SkillKind {
    Drawer,
    Button,
    Door,
}

impl SkillKind {
    pub const ALL: [SkillKind; 3] = [SkillKind::Drawer, SkillKind::Button, SkillKind::Door];

    pub fn name(self) -> &'static str {
        match self {
            SkillKind::Drawer => "drawer",
            SkillKind::Button => "button",
            SkillKind::Door => "door",
        }
    }

    /// The gripper command the skill runs with: every skill pushes or pulls with the fingers
    /// closed into one pad, so the handles can be short and a reference point a few
    /// centimetres off misses them.
    pub fn gripper(self) -> GripperCommand {
        GripperCommand::Close
    }

    /// Whether the skill's object has a heading that a pose can turn: the drawer's and the
    /// door's bar handles do; the button's round top does not, so its pose is its point and a
    /// pose-anchored button skill is the point-anchored one.
    pub fn has_heading(self) -> bool {
        match self {
            SkillKind::Drawer | SkillKind::Door => true,
            SkillKind::Button => false,
        }
    }
}

impl std::str::FromStr for SkillKind {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        SkillKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| Error::arg("skill", format!("unknown skill `{s}` (drawer, button or door)")))
    }
}

impl std::fmt::Display for SkillKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
