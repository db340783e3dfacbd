//! Top level (paper §2.4, Algorithm 1): the learnt grid graph and planning on it.
//!
//! - [`graph`] — grid nodes over x-y, edges unknown / feasible / blocked, saved as JSON.
//! - [`paths`] — shortest feasible paths (with a cost per turn).
//! - [`walker`] — one leg through the mid level, keeping the graph up to date.
//! - [`planner`] — Algorithm 1: plan, walk, replan until the goal.
//! - [`explore`] — learning the graph by visiting the closest frontier node.
//! - [`overlay`] — the graph and the plan as marks in the renderer's `top` frames.

pub mod explore;
pub mod graph;
pub mod overlay;
pub mod paths;
pub mod planner;
pub mod walker;
