//! `hrl-sim`: the MuJoCo Ant of Gymnasium Ant-v5 in arenas (free space, wall boxes, maze maps),
//! the paper's three-level state split, and in-place fall recovery.
//!
//! - [`AntEnv`] is one simulated ant: [`AntEnv::reset`], [`AntEnv::reset_to`], [`AntEnv::step`].
//!   Its model is our own `assets/ant.xml` (same bodies, joints, ranges, gear, options and RK4
//!   integrator as Gymnasium Ant-v5; timestep 0.01, [`FRAME_SKIP`] 5), with the arena's walls
//!   added as world-body box geoms. The same initial state and controls reproduce Gymnasium
//!   Ant-v5's trajectory (tested against a recorded fixture).
//! - [`Arena`] is free space, explicit [`WallBox`]es, or a [`MazeMap`]; [`Arena::builtin`] knows
//!   the names in [`BUILTIN_ARENAS`].
//! - [`Renderer`] draws frames of an [`AntEnv`] headless (EGL), with an agent's [`Overlay`];
//!   [`VideoRecorder`] makes an MP4 of a walk beside it ([`Mp4Encoder`]: OpenH264 and `mp4`).
//! - [`StateLayout`] documents s^l, s^m and s^h dimension by dimension.
//!
//! The crate is synchronous and knows nothing of gRPC; every bad input is a [`SimError`] that names
//! the field. It is the only crate of the workspace that uses `unsafe` (once, to install MuJoCo's
//! log handler).

mod arena;
pub mod bench;
mod env;
mod error;
mod mjcf;
mod overlay;
mod recorder;
mod render;
mod video;

pub use arena::{
    Arena, BUILTIN_ARENAS, CROSS_GOALS, Cell, MAX_COORD, MAX_MAZE_CELLS, MAX_MAZE_SCALE,
    MAX_MAZE_SIDE, MAX_WALL_HEIGHT, MAX_WALLS, MIN_MAZE_SCALE, MazeMap, MazeMapSpec, WallBox,
};
pub use env::{
    ACTION_DIM, AntEnv, AntV5Reward, DT, EnvConfig, FRAME_SKIP, HealthRule, INIT_TORSO_Z,
    MAX_RECOVERY_SHIFT, MAX_STATE_ABS, N_CONTACT, N_CONTACT_BODIES, NQ, NV, Observation,
    StateLayout, StepOutcome, TIMESTEP,
};
pub use error::SimError;
pub use mjcf::{ANT_XML, Gear, ant_xml, arena_xml};
pub use overlay::{MAX_OVERLAY_GEOMS, Mark, Overlay};
pub use recorder::{Recording, VideoOptions, VideoRecorder};
pub use render::{Camera, EGL_PACKAGES, Frame, FrameRequest, MAX_FRAME_SIDE, Renderer};
pub use video::{MAX_VIDEO_FPS, MIN_VIDEO_SIDE, Mp4Encoder, VideoFormat};
