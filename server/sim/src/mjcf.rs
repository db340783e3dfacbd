//! The Ant MJCF (our own `assets/ant.xml`) and the model compiler entry point.

use std::sync::{Arc, Once};

use mujoco_rs::prelude::{MjLogMessage, MjModel, MjtLogLevel};
use serde::{Deserialize, Serialize};

use crate::{SimError, WallBox};

/// Our Ant at gear 150 (Gymnasium Ant-v5's numbers). The single source of the model: the gear-30
/// variant and the arenas are derived from it at load.
pub const ANT_XML: &str = include_str!("../../../assets/ant.xml");

/// The marker in [`ANT_XML`] after which arena wall geoms are inserted.
const ARENA_MARKER: &str = "<!-- hrl:arena -->";

/// Motor gear of the ant's eight actuators.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(try_from = "u32", into = "u32")]
pub enum Gear {
    /// Gear 150: Gymnasium Ant-v5 (paper: free space, cross and skull tasks).
    #[default]
    Gear150,
    /// Gear 30: the weaker ant of the paper's waypoint and complex-maze tasks.
    Gear30,
}

impl Gear {
    /// The numeric gear ratio.
    pub fn value(self) -> u32 {
        match self {
            Gear::Gear150 => 150,
            Gear::Gear30 => 30,
        }
    }
}

impl TryFrom<u32> for Gear {
    type Error = SimError;
    fn try_from(v: u32) -> Result<Self, SimError> {
        match v {
            150 => Ok(Gear::Gear150),
            30 => Ok(Gear::Gear30),
            other => Err(SimError::invalid(
                "gear",
                format!("must be 150 or 30, got {other}"),
            )),
        }
    }
}

impl From<Gear> for u32 {
    fn from(g: Gear) -> u32 {
        g.value()
    }
}

/// The Ant MJCF for `gear` without walls: [`ANT_XML`] itself for gear 150; for gear 30 the same
/// text with every motor's gear changed (this is exactly `assets/ant_gear30.xml`).
pub fn ant_xml(gear: Gear) -> String {
    match gear {
        Gear::Gear150 => ANT_XML.to_owned(),
        Gear::Gear30 => ANT_XML
            .replace("gear=\"150\"", "gear=\"30\"")
            .replace(
                "hrl Ant, gear 150.",
                "hrl Ant, gear 30 (generated from ant.xml: only the motor gears differ).",
            )
            .replace("model=\"hrl_ant\"", "model=\"hrl_ant_gear30\""),
    }
}

/// The full MJCF for `gear` with `walls` as box geoms of the world body, after the floor.
///
/// Wall boxes collide with the ant (`contype`/`conaffinity` 1) and inherit the default geom class
/// (friction, margin) like the floor does. The walls must already be validated
/// ([`WallBox::validate`]): numbers are written with Rust's shortest exact representation.
pub fn arena_xml(gear: Gear, walls: &[WallBox]) -> String {
    let base = ant_xml(gear);
    if walls.is_empty() {
        return base;
    }
    let mut geoms = String::with_capacity(walls.len() * 160);
    for (i, w) in walls.iter().enumerate() {
        let hz = w.height / 2.0;
        geoms.push_str(&format!(
            "\n    <geom name=\"wall_{i}\" type=\"box\" pos=\"{} {} {hz}\" size=\"{} {} {hz}\" \
             contype=\"1\" conaffinity=\"1\" rgba=\"0.7 0.5 0.3 1\"/>",
            w.center[0], w.center[1], w.half_size[0], w.half_size[1],
        ));
    }
    base.replacen(ARENA_MARKER, &format!("{ARENA_MARKER}{geoms}"), 1)
}

static LOG_HOOK: Once = Once::new();

/// Routes MuJoCo's log messages into `tracing`. MuJoCo itself still ends the process after an
/// error-level message (it cannot continue), which is why inputs are validated beforehand.
fn mujoco_log(message: &MjLogMessage) {
    let subject = message.subject();
    let body = message.body().unwrap_or_default();
    match message.level() {
        MjtLogLevel::mjLOG_ERROR => tracing::error!(target: "mujoco", "{subject} {body}"),
        MjtLogLevel::mjLOG_WARNING => tracing::warn!(target: "mujoco", "{subject} {body}"),
        MjtLogLevel::mjLOG_INFO => tracing::info!(target: "mujoco", "{subject} {body}"),
        MjtLogLevel::mjLOG_DEBUG => tracing::debug!(target: "mujoco", "{subject} {body}"),
    }
}

/// Installs the MuJoCo log handler once per process.
fn install_log_hook() {
    LOG_HOOK.call_once(|| {
        #[allow(unsafe_code)]
        // SAFETY: every use of MuJoCo in this program goes through `compile`, which calls this
        // first; `Once` makes any concurrent caller wait until the hook is in place, so no other
        // thread is inside MuJoCo while the handler is set. `mujoco_log` is thread-safe (it only
        // calls `tracing`) and never calls MuJoCo's `log_error`.
        unsafe {
            mujoco_rs::prelude::set_log_handler(mujoco_log);
        }
    });
}

/// Compiles an MJCF string (built by this crate from validated parts).
pub(crate) fn compile(xml: &str) -> Result<Arc<MjModel>, SimError> {
    install_log_hook();
    MjModel::from_xml_string(xml)
        .map(Arc::new)
        .map_err(|e| SimError::ModelCompile(e.to_string()))
}
