//! The shortest path between two points of an arena on its true walls (not the learnt graph):
//! the numerator of a goal episode's path efficiency.
//!
//! Among axis-aligned boxes a shortest path is straight except where it bends round a box's
//! corner, so it is found exactly by Dijkstra on the visibility graph: the two ends and every
//! convex corner of the boxes' union (set [`CORNER_OFFSET`] out diagonally, so that a path may
//! run along a face), an edge wherever the segment meets no box. No clearance is kept from the walls: the ant's body
//! needs some, so the true path of any walker is longer, and the efficiency errs low rather
//! than high.

use std::collections::BinaryHeap;

use hrl_sim::WallBox;

use crate::top::paths::Entry;

/// How far out from each box corner its visibility node lies, in x and y (metres).
pub const CORNER_OFFSET: f64 = 1e-6;

/// Most boxes a search takes on (the visibility test is quadratic in the corners).
const MAX_WALLS: usize = 2_000;

/// Whether the segment `a`–`b` meets the box (its closed x-y rectangle): the slab test.
fn segment_hits(w: &WallBox, a: [f64; 2], b: [f64; 2]) -> bool {
    let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
    for k in 0..2 {
        let (lo, hi) = (w.center[k] - w.half_size[k], w.center[k] + w.half_size[k]);
        let d = b[k] - a[k];
        if d.abs() < 1e-12 {
            if a[k] < lo || a[k] > hi {
                return false;
            }
        } else {
            let (mut u, mut v) = ((lo - a[k]) / d, (hi - a[k]) / d);
            if u > v {
                std::mem::swap(&mut u, &mut v);
            }
            t0 = t0.max(u);
            t1 = t1.min(v);
            if t0 > t1 {
                return false;
            }
        }
    }
    true
}

fn inside(walls: &[WallBox], p: [f64; 2]) -> bool {
    walls.iter().any(|w| w.contains(p, 0.0))
}

fn clear(walls: &[WallBox], a: [f64; 2], b: [f64; 2]) -> bool {
    !walls.iter().any(|w| segment_hits(w, a, b))
}

/// Length of the shortest wall-free path from `from` to `to` within the rectangle
/// `min`..`max`, in metres; `None` when either end is inside a wall or outside the
/// rectangle, no path exists, or there are more than `MAX_WALLS` boxes.
pub fn free_path_length(
    walls: &[WallBox],
    min: [f64; 2],
    max: [f64; 2],
    from: [f64; 2],
    to: [f64; 2],
) -> Option<f64> {
    let within = |p: [f64; 2]| (0..2).all(|k| p[k] >= min[k] && p[k] <= max[k]);
    if !within(from) || !within(to) || inside(walls, from) || inside(walls, to) {
        return None;
    }
    if clear(walls, from, to) {
        return Some((to[0] - from[0]).hypot(to[1] - from[1]));
    }
    if walls.len() > MAX_WALLS {
        return None;
    }
    // Node 0 is `from`, node 1 `to`, the rest the free corners inside the rectangle.
    let mut nodes = vec![from, to];
    for w in walls {
        for (sx, sy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
            let c = [
                w.center[0] + sx * (w.half_size[0] + CORNER_OFFSET),
                w.center[1] + sy * (w.half_size[1] + CORNER_OFFSET),
            ];
            // Only a convex corner of the walls' union can be a bend: a path never bends at
            // a corner where another box adjoins (both sides of it must be free).
            let back_x = [c[0] - 2.0 * sx * CORNER_OFFSET, c[1]];
            let back_y = [c[0], c[1] - 2.0 * sy * CORNER_OFFSET];
            if within(c) && [c, back_x, back_y].iter().all(|&p| !inside(walls, p)) {
                nodes.push(c);
            }
        }
    }
    let length = |i: usize, j: usize| (nodes[j][0] - nodes[i][0]).hypot(nodes[j][1] - nodes[i][1]);
    let mut dist = vec![f64::INFINITY; nodes.len()];
    let mut done = vec![false; nodes.len()];
    let mut heap = BinaryHeap::from([Entry(0.0, 0)]);
    dist[0] = 0.0;
    while let Some(Entry(d, i)) = heap.pop() {
        if i == 1 {
            return Some(d);
        }
        if std::mem::replace(&mut done[i], true) {
            continue;
        }
        for j in 1..nodes.len() {
            let nd = d + length(i, j);
            if !done[j] && nd < dist[j] && clear(walls, nodes[i], nodes[j]) {
                dist[j] = nd;
                heap.push(Entry(nd, j));
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wall(cx: f64, cy: f64, hx: f64, hy: f64) -> WallBox {
        WallBox {
            center: [cx, cy],
            half_size: [hx, hy],
            height: 1.0,
        }
    }

    #[test]
    fn open_floor_is_the_straight_line() {
        let d = free_path_length(&[], [-5.0, -5.0], [5.0, 5.0], [-3.0, -1.0], [2.0, 3.0]);
        assert_eq!(d, Some(41f64.sqrt()));
    }

    #[test]
    fn a_wall_in_the_way_is_walked_around_its_corner() {
        // A thin wall on x = 0 from y = -2 to 2: from (-2, 0) to (2, 0) the shortest path
        // goes over its top face, between the corners (-0.05, 2) and (0.05, 2).
        let walls = [wall(0.0, 0.0, 0.05, 2.0)];
        let d = free_path_length(&walls, [-4.0, -4.0], [4.0, 4.0], [-2.0, 0.0], [2.0, 0.0])
            .expect("a path");
        // Around the wall's 0.1 m thickness: 2 * sqrt(1.95² + 2²) + 0.1.
        let exact = 2.0 * (1.95_f64.powi(2) + 4.0).sqrt() + 0.1;
        assert!((d - exact).abs() < 1e-4, "{d} vs {exact}");
    }

    #[test]
    fn a_closed_room_or_a_point_in_a_wall_has_no_path() {
        let room = [
            wall(0.0, 2.0, 2.5, 0.5),
            wall(0.0, -2.0, 2.5, 0.5),
            wall(2.0, 0.0, 0.5, 2.5),
            wall(-2.0, 0.0, 0.5, 2.5),
        ];
        let (min, max) = ([-6.0, -6.0], [6.0, 6.0]);
        assert_eq!(
            free_path_length(&room, min, max, [0.0, 0.0], [4.0, 4.0]),
            None
        );
        assert_eq!(
            free_path_length(&room, min, max, [0.0, 2.0], [0.0, 0.0]),
            None
        );
        assert_eq!(
            free_path_length(&room, min, max, [9.0, 0.0], [0.0, 0.0]),
            None
        );
    }

    #[test]
    fn the_u_maze_path_is_around_the_middle_wall() {
        let arena = hrl_sim::Arena::builtin("antmaze-umaze").expect("arena");
        let hrl_sim::Arena::Maze(map) = &arena else {
            panic!("a maze");
        };
        let start = arena.start();
        let goal = map.goal_positions()[0];
        let walls = arena.walls();
        let (min, max) = (
            [start[0] - 8.0, start[1] - 8.0],
            [start[0] + 16.0, start[1] + 16.0],
        );
        let d = free_path_length(&walls, min, max, start, goal).expect("a path");
        // Start and goal 8 m apart on either side of a wall two 4 m cells long: round its end
        // through its two corners, 1.5 and 0.5 cells off each centre, and one cell between
        // them: 2 * 4 * sqrt(1.5² + 0.5²) + 4 = 16.65 m (the cell centres' path is 24 m).
        let straight = (goal[0] - start[0]).hypot(goal[1] - start[1]);
        assert!((straight - 8.0).abs() < 1e-9, "{straight}");
        let exact = 8.0 * (1.5_f64.powi(2) + 0.25).sqrt() + 4.0;
        assert!((d - exact).abs() < 1e-4, "{d} vs {exact}");
    }

    #[test]
    fn complex_maze_paths_lie_between_the_straight_line_and_the_cell_path() {
        let arena = hrl_sim::Arena::builtin("complex").expect("arena");
        let hrl_sim::Arena::Maze(map) = &arena else {
            panic!("a maze");
        };
        let walls = arena.walls();
        let (min, max) = ([-1e3, -1e3], [1e3, 1e3]);
        let cells = map.free_cells();
        let from = cells[0];
        // Breadth-first cell steps from `from`: the path through cell centres is wall-free.
        let mut steps = std::collections::HashMap::from([(from, 0_usize)]);
        let mut queue = std::collections::VecDeque::from([from]);
        while let Some((r, c)) = queue.pop_front() {
            let n = steps[&(r, c)];
            for (dr, dc) in [(0, 1), (1, 0), (0, -1), (-1, 0)] {
                let (r2, c2) = (r as i64 + dr, c as i64 + dc);
                let next = (r2 as usize, c2 as usize);
                if r2 >= 0
                    && c2 >= 0
                    && map.cell(next.0, next.1).is_some_and(|x| x.is_free())
                    && !steps.contains_key(&next)
                {
                    steps.insert(next, n + 1);
                    queue.push_back(next);
                }
            }
        }
        let a = map.cell_center(from.0, from.1);
        for (&(r, c), &n) in &steps {
            let b = map.cell_center(r, c);
            let d = free_path_length(&walls, min, max, a, b).expect("a path");
            let straight = (b[0] - a[0]).hypot(b[1] - a[1]);
            let cell_path = n as f64 * map.scale();
            assert!(
                d >= straight - 1e-9 && d <= cell_path + 1e-9,
                "{d}: {straight}..{cell_path}"
            );
        }
    }
}
