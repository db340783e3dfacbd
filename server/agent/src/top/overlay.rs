//! The agent's knowledge as an [`Overlay`] for the renderer's `top` frames: visited nodes,
//! feasible and blocked edges, the plan still to walk, the subgoal and the goal.

use hrl_sim::{Mark, Overlay};

use super::graph::{EdgeState, GridGraph, NodeId};

/// Where the agent is headed, for [`overlay`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Heading<'a> {
    /// The rest of the plan (the last node reached, then the subgoals to come).
    pub path: &'a [NodeId],
    /// The subgoal being walked to.
    pub subgoal: Option<NodeId>,
    /// The goal (x, y): a navigation's goal, or an exploration's target node.
    pub goal: Option<[f64; 2]>,
}

/// `graph` and `heading` as marks.
pub fn overlay(graph: &GridGraph, heading: Heading<'_>) -> Overlay {
    let mut o = Overlay::default();
    for edge in graph.known_edges() {
        let mark = match edge.state {
            EdgeState::Feasible => Mark::FeasibleEdge,
            EdgeState::Blocked => Mark::BlockedEdge,
            EdgeState::Unknown => continue,
        };
        o.segments
            .push((graph.position(edge.a), graph.position(edge.b), mark));
    }
    o.points.extend(
        graph
            .visited_nodes()
            .into_iter()
            .map(|n| (graph.position(n), Mark::VisitedNode)),
    );
    for leg in heading.path.windows(2) {
        o.segments
            .push((graph.position(leg[0]), graph.position(leg[1]), Mark::Path));
    }
    if let Some(s) = heading.subgoal {
        o.points.push((graph.position(s), Mark::Subgoal));
    }
    if let Some(g) = heading.goal {
        o.points.push((g, Mark::Goal));
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::top::graph::GraphConfig;

    #[test]
    fn marks_follow_the_graph_and_the_heading() -> crate::error::Result<()> {
        let cfg = GraphConfig {
            bounds: Some(crate::top::graph::GridBounds {
                min: [0.0, 0.0],
                max: [3.0, 3.0],
            }),
            ..GraphConfig::default()
        };
        let mut g = GridGraph::new(&cfg)?;
        let (a, b, c) = (NodeId::new(0, 0), NodeId::new(1, 0), NodeId::new(1, 1));
        g.mark_visited(a)?;
        g.mark_visited(b)?;
        g.mark_edge(a, b, EdgeState::Feasible)?;
        g.mark_edge(b, c, EdgeState::Blocked)?;
        let o = overlay(
            &g,
            Heading {
                path: &[a, b],
                subgoal: Some(b),
                goal: Some([9.0, 9.0]),
            },
        );
        let count = |m: Mark| {
            o.points.iter().filter(|p| p.1 == m).count()
                + o.segments.iter().filter(|s| s.2 == m).count()
        };
        assert_eq!(count(Mark::VisitedNode), 2);
        assert_eq!(count(Mark::FeasibleEdge), 1);
        assert_eq!(count(Mark::BlockedEdge), 1);
        assert_eq!(count(Mark::Path), 1);
        assert_eq!(count(Mark::Subgoal), 1);
        assert_eq!(o.points.last(), Some(&([9.0, 9.0], Mark::Goal)));
        Ok(())
    }
}
