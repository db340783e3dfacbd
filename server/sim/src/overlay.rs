//! What an agent knows, drawn into a frame as MuJoCo decoration geoms, so that it is in the
//! same picture as the ant: visited nodes, feasible and blocked edges, the planned path, the
//! current subgoal and the goal.
//!
//! Nodes, feasible edges and the path lie on the floor (the ant walks over them); blocked
//! edges are drawn just above the tallest wall, because most of them cross one.

use std::collections::BTreeMap;

use mujoco_rs::prelude::{MjtGeom, MjvScene};

/// Largest number of geoms an overlay draws; what is beyond is left out (a 64×64 maze's
/// whole graph is about 12,000 edges and nodes, and no frame of ours needs more).
pub const MAX_OVERLAY_GEOMS: usize = 16_384;

/// What one mark of an overlay stands for; it sets its colour, size and height.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Mark {
    /// A node the agent has visited (a small blue square).
    VisitedNode,
    /// An edge found feasible (a thin green line).
    FeasibleEdge,
    /// An edge found blocked (a thin red line, above the walls).
    BlockedEdge,
    /// A leg of the planned path (a thick yellow line).
    Path,
    /// The subgoal being walked to (an orange ball).
    Subgoal,
    /// The goal (a magenta ball).
    Goal,
}

impl Mark {
    fn rgba(self) -> [f32; 4] {
        match self {
            Self::VisitedNode => [0.20, 0.45, 1.00, 1.0],
            Self::FeasibleEdge => [0.10, 0.85, 0.25, 1.0],
            Self::BlockedEdge => [0.95, 0.10, 0.10, 1.0],
            Self::Path => [1.00, 0.85, 0.05, 1.0],
            Self::Subgoal => [1.00, 0.55, 0.00, 1.0],
            Self::Goal => [0.95, 0.05, 0.85, 1.0],
        }
    }
}

/// An overlay: points and segments in arena coordinates (x, y in metres).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overlay {
    /// Marked points (nodes, subgoal, goal).
    pub points: Vec<([f64; 2], Mark)>,
    /// Marked segments (edges, path legs).
    pub segments: Vec<([f64; 2], [f64; 2], Mark)>,
}

/// Height of floor marks, metres (above the floor's plane, below the ant's body).
const FLOOR_Z: f64 = 0.02;
/// Line widths in pixels (MuJoCo's line geoms).
const EDGE_WIDTH: f64 = 2.0;
const PATH_WIDTH: f64 = 5.0;
/// Half the side of a node's square, and the radius of the subgoal and goal balls, metres.
const NODE_HALF: f64 = 0.12;
const BALL_RADIUS: f64 = 0.3;

impl Overlay {
    /// How many geoms [`Self::draw`] adds (before [`MAX_OVERLAY_GEOMS`] cuts it).
    pub fn geoms(&self) -> usize {
        (self.points.len() + self.segments.len()).min(MAX_OVERLAY_GEOMS)
    }

    /// Adds the marks to `scene` as decoration geoms (after `mjv_updateScene`, which clears
    /// them), as many as the scene has room for. `wall_top` is the tallest wall's height.
    pub(crate) fn draw(&self, scene: &mut MjvScene, wall_top: f64) {
        let above_walls = wall_top + 0.02;
        let z = |mark: Mark| match mark {
            Mark::BlockedEdge => above_walls,
            Mark::Path => FLOOR_Z + 0.01,
            Mark::Subgoal | Mark::Goal => BALL_RADIUS,
            Mark::VisitedNode | Mark::FeasibleEdge => FLOOR_Z,
        };
        // Segments first: the path over the edges, and balls over everything.
        let mut segments = joined(&self.segments);
        segments.sort_by_key(|s| s.2 == Mark::Path);
        let mut points: Vec<&([f64; 2], Mark)> = self.points.iter().collect();
        points.sort_by_key(|p| p.1 != Mark::VisitedNode);
        for (a, b, mark) in segments.iter().take(MAX_OVERLAY_GEOMS) {
            let width = if *mark == Mark::Path {
                PATH_WIDTH
            } else {
                EDGE_WIDTH
            };
            let h = z(*mark);
            // SAFETY: a decoration geom with no material or texture (-1, mjv_initGeom's).
            #[allow(unsafe_code)]
            let Ok(g) = (unsafe {
                scene.try_create_geom(MjtGeom::mjGEOM_LINE, None, None, None, Some(mark.rgba()))
            }) else {
                return;
            };
            g.connect(width, [a[0], a[1], h], [b[0], b[1], h]);
        }
        for (p, mark) in points {
            let (kind, size) = match mark {
                Mark::VisitedNode => (MjtGeom::mjGEOM_BOX, [NODE_HALF, NODE_HALF, 0.005]),
                _ => (MjtGeom::mjGEOM_SPHERE, [BALL_RADIUS; 3]),
            };
            // SAFETY: as above.
            #[allow(unsafe_code)]
            let created = unsafe {
                scene.try_create_geom(
                    kind,
                    Some(size),
                    Some([p[0], p[1], z(*mark)]),
                    None,
                    Some(mark.rgba()),
                )
            };
            if created.is_err() {
                return;
            }
        }
    }
}

/// `segments` with the ones of one mark that continue each other along a row or a column
/// joined into one line. A grid graph's edges are mostly unit steps along rows and columns,
/// and every geom is a draw call of its own (about 25 µs on llvmpipe), so a row of 20
/// feasible edges drawn as one line saves most of an explored maze's overlay time. The
/// pixels are the same: the joined line covers exactly the segments it replaces.
fn joined(segments: &[([f64; 2], [f64; 2], Mark)]) -> Vec<([f64; 2], [f64; 2], Mark)> {
    // (mark, axis, the coordinate that stays fixed) → spans along the other axis.
    let mut lines: BTreeMap<(Mark, usize, u64), Vec<(f64, f64)>> = BTreeMap::new();
    let mut out = Vec::new();
    for &(a, b, mark) in segments {
        let axis = if a[1] == b[1] {
            0
        } else if a[0] == b[0] {
            1
        } else {
            out.push((a, b, mark));
            continue;
        };
        let fixed = a[1 - axis];
        lines
            .entry((mark, axis, fixed.to_bits()))
            .or_default()
            .push((a[axis].min(b[axis]), a[axis].max(b[axis])));
    }
    for ((mark, axis, fixed), mut spans) in lines {
        let fixed = f64::from_bits(fixed);
        let at = |v: f64| {
            let mut p = [fixed; 2];
            p[axis] = v;
            p
        };
        spans.sort_by(|x, y| x.0.total_cmp(&y.0));
        let mut current: Option<(f64, f64)> = None;
        for (lo, hi) in spans {
            current = match current {
                Some((l, h)) if lo <= h => Some((l, h.max(hi))),
                Some((l, h)) => {
                    out.push((at(l), at(h), mark));
                    Some((lo, hi))
                }
                None => Some((lo, hi)),
            };
        }
        if let Some((l, h)) = current {
            out.push((at(l), at(h), mark));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn touching_segments_along_a_line_join_and_others_stay() {
        let (e, b) = (Mark::FeasibleEdge, Mark::BlockedEdge);
        let segments = vec![
            ([1.0, 0.0], [2.0, 0.0], e),
            ([0.0, 0.0], [1.0, 0.0], e),
            ([3.0, 0.0], [4.0, 0.0], e), // a gap: a line of its own
            ([2.0, 0.0], [2.0, 1.0], e), // the other axis
            ([2.0, 1.0], [2.0, 2.0], e),
            ([1.0, 0.0], [2.0, 0.0], b), // another mark
            ([0.0, 0.0], [1.0, 1.0], e), // diagonal: kept as it is
        ];
        let mut got = joined(&segments);
        got.sort_by(|x, y| format!("{x:?}").cmp(&format!("{y:?}")));
        let mut want = vec![
            ([0.0, 0.0], [2.0, 0.0], e),
            ([3.0, 0.0], [4.0, 0.0], e),
            ([2.0, 0.0], [2.0, 2.0], e),
            ([1.0, 0.0], [2.0, 0.0], b),
            ([0.0, 0.0], [1.0, 1.0], e),
        ];
        want.sort_by(|x, y| format!("{x:?}").cmp(&format!("{y:?}")));
        assert_eq!(got, want);
    }
}
