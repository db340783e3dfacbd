//! Filming an agent's walk: the recorder an exploration or a navigation feeds (hrl-sim's
//! [`VideoRecorder`]) and the overlay of what the agent knows. The videos are kept by
//! [`crate::videos::Videos`].

use hrl_agent::top::overlay::{Heading, overlay};
use hrl_sim::{Overlay, Recording, VideoRecorder};

use super::*;
use crate::videos::VideoSpec;

/// A walk's recorder with what it needs to draw the overlay.
pub(super) struct Filming {
    recorder: VideoRecorder,
    spec: VideoSpec,
}

impl Filming {
    /// Starts filming `env` (the first frame is rendered before this returns, so that a
    /// machine without EGL says so before the walk).
    pub(super) fn start(
        env: &AntEnv,
        spec: &VideoSpec,
        max_frames: u64,
        first: impl FnOnce() -> Overlay,
    ) -> Result<Self, ServerError> {
        let first = spec.overlay.then(first);
        let recorder = VideoRecorder::start(env, spec.options(max_frames), first)
            .map_err(|e| video_error(e, "video"))?;
        Ok(Self {
            recorder,
            spec: spec.clone(),
        })
    }

    /// After every step of the walk.
    pub(super) fn step(&mut self, env: &AntEnv, draw: impl FnOnce() -> Overlay) {
        let overlay = self.spec.overlay;
        self.recorder.step(env, || overlay.then(draw));
    }

    /// The finished video.
    pub(super) fn finish(self) -> Result<(VideoSpec, Recording), ServerError> {
        let recording = self
            .recorder
            .finish()
            .map_err(|e| video_error(e, "video"))?;
        Ok((self.spec, recording))
    }
}

/// A recorder's request error under `field.`; other errors unchanged.
fn video_error(e: hrl_sim::SimError, field: &str) -> ServerError {
    match e {
        hrl_sim::SimError::InvalidArgument { field: f, reason } => {
            ServerError::invalid(format!("{field}.{f}"), reason)
        }
        other => ServerError::Sim(other),
    }
}

/// The overlay of a graph walk: `graph`, the plan and subgoal, and the goal.
pub(super) fn walk_overlay(
    graph: &GridGraph,
    path: &[hrl_agent::NodeId],
    subgoal: Option<hrl_agent::NodeId>,
    goal: Option<[f64; 2]>,
) -> Overlay {
    overlay(
        graph,
        Heading {
            path,
            subgoal,
            goal,
        },
    )
}
