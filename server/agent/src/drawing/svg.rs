//! Pictures as standalone SVG text (no drawing dependency): an arena with the learnt graph, a
//! trajectory and goals ([`render_svg`]), and a line chart of curves ([`line_chart_svg`]).

use std::fmt::Write;

use hrl_sim::WallBox;

use crate::drawing::curves::{COLOURS, fmt_tick, tick_step, xml_escape};
use crate::top::graph::{EdgeState, GridGraph};

/// What [`render_svg`] draws, in arena coordinates (metres, y up).
#[derive(Debug, Clone)]
pub struct Picture<'a> {
    /// The arena's wall boxes ([`hrl_sim::Arena::walls`]).
    pub walls: Vec<WallBox>,
    /// The learnt graph: visited nodes, feasible and blocked edges.
    pub graph: Option<&'a GridGraph>,
    /// The ant's x-y path, drawn as a polyline (its first point marked as the start).
    pub trajectory: &'a [[f64; 2]],
    /// Goals, drawn as rings.
    pub goals: &'a [[f64; 2]],
    /// A line of text above the picture.
    pub title: String,
}

/// Largest side of the drawing area, in pixels.
const MAX_SIDE_PX: f64 = 800.0;
/// Pixels per metre are kept within these (tiny arenas are not blown up without limit).
const SCALE_RANGE: (f64, f64) = (4.0, 80.0);

const WALL_FILL: &str = "#6b6b6b";
const FEASIBLE: &str = "#2ca02c";
const BLOCKED: &str = "#d62728";
const VISITED: &str = "#1f77b4";
const UNKNOWN: &str = "#c8c8c8";
const TRAJECTORY: &str = "#ff7f0e";
const GOAL: &str = "#9467bd";

#[derive(Clone, Copy)]
struct Extent {
    min: [f64; 2],
    max: [f64; 2],
}

impl Extent {
    fn grow(e: &mut Option<Extent>, lo: [f64; 2], hi: [f64; 2]) {
        if lo.iter().chain(&hi).any(|v| !v.is_finite()) {
            return;
        }
        let g = e.get_or_insert(Extent { min: lo, max: hi });
        for d in 0..2 {
            g.min[d] = g.min[d].min(lo[d]);
            g.max[d] = g.max[d].max(hi[d]);
        }
    }
}

/// An SVG picture (a String) of an arena's walls, a graph (nodes by state, edges by state), a
/// trajectory and goals, in arena coordinates, y up.
///
/// Every wall is one `<rect class="wall">`, every visited node a `<circle class="node
/// visited">` (unvisited nodes are small grey dots, `class="node unknown"`), every known edge a
/// `<line class="edge feasible">` or `<line class="edge blocked">` (dashed), the trajectory a
/// `<polyline class="trajectory">` and every goal a `<circle class="goal">`. Non-finite points
/// are left out.
pub fn render_svg(picture: &Picture) -> String {
    let mut ext: Option<Extent> = None;
    for w in &picture.walls {
        let (c, h) = (w.center, w.half_size);
        Extent::grow(
            &mut ext,
            [c[0] - h[0], c[1] - h[1]],
            [c[0] + h[0], c[1] + h[1]],
        );
    }
    if let Some(g) = picture.graph {
        let o = g.origin();
        let sp = g.spacing();
        let sh = g.shape();
        let far = [
            o[0] + (sh[0] - 1) as f64 * sp[0],
            o[1] + (sh[1] - 1) as f64 * sp[1],
        ];
        Extent::grow(&mut ext, o, far);
    }
    for p in picture.trajectory.iter().chain(picture.goals) {
        Extent::grow(&mut ext, *p, *p);
    }
    let e = ext.unwrap_or(Extent {
        min: [-1.0, -1.0],
        max: [1.0, 1.0],
    });
    let margin = 0.5;
    let (x0, y1) = (e.min[0] - margin, e.max[1] + margin);
    let span = [
        (e.max[0] - e.min[0] + 2.0 * margin).max(1e-3),
        (e.max[1] - e.min[1] + 2.0 * margin).max(1e-3),
    ];
    let scale = (MAX_SIDE_PX / span[0].max(span[1])).clamp(SCALE_RANGE.0, SCALE_RANGE.1);
    let (pad, top) = (10.0, 34.0);
    let width = (span[0] * scale + 2.0 * pad).ceil();
    let height = (span[1] * scale + pad + top).ceil();
    // y up: larger y is higher on the page.
    let px = |x: f64| pad + (x - x0) * scale;
    let py = |y: f64| top + (y1 - y) * scale;

    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(
        s,
        r#"<rect class="background" width="{width}" height="{height}" fill="white"/>"#
    );
    let _ = writeln!(
        s,
        r#"<text x="{pad}" y="22" font-size="15">{}</text>"#,
        xml_escape(&picture.title)
    );
    for w in &picture.walls {
        let (c, h) = (w.center, w.half_size);
        if c.iter().chain(&h).any(|v| !v.is_finite()) {
            continue;
        }
        let _ = writeln!(
            s,
            r#"<rect class="wall" x="{:.2}" y="{:.2}" width="{:.2}" height="{:.2}" fill="{WALL_FILL}"/>"#,
            px(c[0] - h[0]),
            py(c[1] + h[1]),
            2.0 * h[0] * scale,
            2.0 * h[1] * scale
        );
    }
    if let Some(g) = picture.graph {
        let r_node = (0.12 * scale * g.spacing()[0].min(g.spacing()[1])).clamp(1.5, 6.0);
        for edge in g.known_edges() {
            let (a, b) = (g.position(edge.a), g.position(edge.b));
            let (class, colour, dash) = match edge.state {
                EdgeState::Feasible => ("feasible", FEASIBLE, ""),
                EdgeState::Blocked => ("blocked", BLOCKED, r#" stroke-dasharray="3 2""#),
                EdgeState::Unknown => continue,
            };
            let _ = writeln!(
                s,
                r#"<line class="edge {class}" x1="{:.2}" y1="{:.2}" x2="{:.2}" y2="{:.2}" stroke="{colour}" stroke-width="2"{dash}/>"#,
                px(a[0]),
                py(a[1]),
                px(b[0]),
                py(b[1])
            );
        }
        for n in g.nodes() {
            let p = g.position(n);
            let (class, colour, r) = if g.is_visited(n) {
                ("visited", VISITED, r_node)
            } else {
                ("unknown", UNKNOWN, r_node * 0.5)
            };
            let _ = writeln!(
                s,
                r#"<circle class="node {class}" cx="{:.2}" cy="{:.2}" r="{r:.2}" fill="{colour}"/>"#,
                px(p[0]),
                py(p[1])
            );
        }
    }
    let finite: Vec<[f64; 2]> = picture
        .trajectory
        .iter()
        .copied()
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .collect();
    if !finite.is_empty() {
        let mut pts = String::new();
        for p in &finite {
            let _ = write!(pts, "{:.2},{:.2} ", px(p[0]), py(p[1]));
        }
        let _ = writeln!(
            s,
            r#"<polyline class="trajectory" fill="none" stroke="{TRAJECTORY}" stroke-width="1.5" stroke-opacity="0.8" points="{}"/>"#,
            pts.trim_end()
        );
        let p = finite[0];
        let _ = writeln!(
            s,
            r#"<rect class="start" x="{:.2}" y="{:.2}" width="8" height="8" fill="{TRAJECTORY}"/>"#,
            px(p[0]) - 4.0,
            py(p[1]) - 4.0
        );
    }
    for g in picture.goals {
        if g.iter().any(|v| !v.is_finite()) {
            continue;
        }
        let _ = writeln!(
            s,
            r#"<circle class="goal" cx="{:.2}" cy="{:.2}" r="7" fill="none" stroke="{GOAL}" stroke-width="3"/>"#,
            px(g[0]),
            py(g[1])
        );
    }
    s.push_str("</svg>\n");
    s
}

/// A line chart: one polyline per named series of (x, y) points, x from 0, with a legend.
pub fn line_chart_svg(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(String, Vec<(f64, f64)>)],
) -> String {
    let pts = series
        .iter()
        .flat_map(|(_, p)| p.iter())
        .filter(|p| p.0.is_finite() && p.1.is_finite());
    let x_max = pts.clone().map(|p| p.0).fold(0.0, f64::max).max(1.0);
    let (mut y_min, mut y_max) = pts.fold((0.0_f64, f64::NEG_INFINITY), |(lo, hi), p| {
        (lo.min(p.1), hi.max(p.1))
    });
    if !y_max.is_finite() || y_max - y_min < 1e-9 {
        y_max = y_min + 1.0;
    }
    if !y_min.is_finite() {
        y_min = 0.0;
    }
    let ys = tick_step(y_max - y_min, 6.0);
    let (y_lo, y_hi) = ((y_min / ys).floor() * ys, (y_max / ys).ceil() * ys);
    let xs = tick_step(x_max, 6.0);
    let x_hi = (x_max / xs).ceil() * xs;
    let (w, h, left, right, top, bottom) = (800.0, 480.0, 70.0, 150.0, 40.0, 50.0);
    let (pw, ph) = (w - left - right, h - top - bottom);
    let sx = |x: f64| left + x / x_hi * pw;
    let sy = |y: f64| top + (y_hi - y) / (y_hi - y_lo) * ph;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="22" text-anchor="middle" font-size="15">{}</text>"#,
        left + pw / 2.0,
        xml_escape(title)
    );
    let mut y = y_lo;
    while y <= y_hi + ys * 1e-6 {
        let p = sy(y);
        let _ = writeln!(
            s,
            r##"<line x1="{left}" y1="{p:.1}" x2="{:.1}" y2="{p:.1}" stroke="#ddd"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
            left + pw,
            left - 6.0,
            p + 4.0,
            fmt_tick(y)
        );
        y += ys;
    }
    let mut x = 0.0;
    while x <= x_hi + xs * 1e-6 {
        let p = sx(x);
        let _ = writeln!(
            s,
            r##"<line x1="{p:.1}" y1="{top}" x2="{p:.1}" y2="{:.1}" stroke="#eee"/><text x="{p:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
            top + ph,
            top + ph + 18.0,
            fmt_tick(x)
        );
        x += xs;
    }
    let _ = writeln!(
        s,
        r##"<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="none" stroke="#333"/>"##
    );
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
        left + pw / 2.0,
        h - 10.0,
        xml_escape(x_label)
    );
    let _ = writeln!(
        s,
        r#"<text transform="translate(18 {}) rotate(-90)" text-anchor="middle">{}</text>"#,
        top + ph / 2.0,
        xml_escape(y_label)
    );
    for (i, (name, points)) in series.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let mut poly = String::new();
        for &(x, y) in points.iter().filter(|p| p.0.is_finite() && p.1.is_finite()) {
            let _ = write!(poly, "{:.1},{:.1} ", sx(x), sy(y));
        }
        if !poly.is_empty() {
            let _ = writeln!(
                s,
                r#"<polyline fill="none" stroke="{colour}" stroke-width="1.5" points="{}"/>"#,
                poly.trim_end()
            );
        }
        let ly = top + 10.0 + 20.0 * i as f64;
        let lx = left + pw + 15.0;
        let _ = writeln!(
            s,
            r#"<line x1="{lx}" y1="{ly}" x2="{}" y2="{ly}" stroke="{colour}" stroke-width="3"/><text x="{}" y="{}">{}</text>"#,
            lx + 20.0,
            lx + 26.0,
            ly + 4.0,
            xml_escape(name)
        );
    }
    s.push_str("</svg>\n");
    s
}

/// Checks that `svg` is well formed XML as far as tags go: every `<name ...>` is closed by
/// `</name>` in order, self-closing tags stand alone, and there is one root element.
/// Returns the tag names in document order (for counting), or what is wrong.
#[cfg(test)]
pub(crate) fn check_tags(svg: &str) -> Result<Vec<String>, String> {
    let mut stack: Vec<String> = Vec::new();
    let mut names = Vec::new();
    let mut rest = svg;
    let mut roots = 0;
    while let Some(i) = rest.find('<') {
        let after = &rest[i + 1..];
        let j = after.find('>').ok_or("unterminated tag")?;
        let tag = &after[..j];
        rest = &after[j + 1..];
        if tag.contains('<') {
            return Err(format!("`<` inside tag {tag:?}"));
        }
        if let Some(name) = tag.strip_prefix('/') {
            let open = stack.pop().ok_or(format!("`</{name}>` closes nothing"))?;
            if open != name.trim() {
                return Err(format!("`<{open}>` closed by `</{name}>`"));
            }
            continue;
        }
        let name: String = tag
            .chars()
            .take_while(|c| !c.is_whitespace() && *c != '/')
            .collect();
        if name.is_empty() {
            return Err(format!("tag without a name: {tag:?}"));
        }
        if !tag.matches('"').count().is_multiple_of(2) {
            return Err(format!("unbalanced quotes in {tag:?}"));
        }
        if stack.is_empty() {
            roots += 1;
        }
        names.push(name.clone());
        if !tag.ends_with('/') {
            stack.push(name);
        }
    }
    if let Some(open) = stack.pop() {
        return Err(format!("`<{open}>` never closed"));
    }
    if roots != 1 {
        return Err(format!("{roots} root elements"));
    }
    Ok(names)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::top::graph::{GraphConfig, NodeId};
    use hrl_sim::Arena;

    fn attr(tag_line: &str, name: &str) -> f64 {
        let key = format!(" {name}=\"");
        let i = tag_line.find(&key).expect("attribute") + key.len();
        let j = tag_line[i..].find('"').expect("closing quote") + i;
        tag_line[i..j].parse().expect("number")
    }

    #[test]
    fn cross_with_graph_trajectory_and_goals_is_well_formed() {
        let arena = Arena::builtin("cross").expect("cross");
        let walls = arena.walls();
        let mut graph = GridGraph::for_arena(&arena, &GraphConfig::default()).expect("graph");
        let start = graph.nearest_node([0.0, 0.0]);
        let right = NodeId::new(start.ix + 1, start.iy);
        let up = NodeId::new(start.ix, start.iy + 1);
        let mut changes = Vec::new();
        graph.mark_visited(start).expect("visit");
        graph.record_move(start, right, &mut changes).expect("move");
        graph
            .mark_edge(start, up, EdgeState::Blocked)
            .expect("block");
        let trajectory = [[0.0, 0.0], [0.5, 0.1], [1.0, 0.0], [f64::NAN, 0.0]];
        let goals = [[6.0, -6.0], [6.0, 6.0], [12.0, 0.0]];
        let svg = render_svg(&Picture {
            walls: walls.clone(),
            graph: Some(&graph),
            trajectory: &trajectory,
            goals: &goals,
            title: "cross <seed 0> & graph".into(),
        });
        let names = check_tags(&svg).expect("well formed");
        assert_eq!(names[0], "svg");
        assert!(svg.starts_with("<svg xmlns=\"http://www.w3.org/2000/svg\""));
        assert_eq!(svg.matches("class=\"wall\"").count(), walls.len());
        assert_eq!(walls.len(), 12);
        assert_eq!(svg.matches("class=\"node visited\"").count(), 2);
        assert_eq!(
            svg.matches("class=\"node ").count(),
            graph.counts().nodes,
            "one circle per node"
        );
        assert_eq!(svg.matches("class=\"edge feasible\"").count(), 1);
        assert_eq!(svg.matches("class=\"edge blocked\"").count(), 1);
        assert_eq!(svg.matches("class=\"goal\"").count(), 3);
        assert_eq!(svg.matches("<polyline").count(), 1);
        assert!(svg.contains("cross &lt;seed 0&gt; &amp; graph"));
        assert!(!svg.contains("NaN") && !svg.contains("inf"));
        // The trajectory keeps its three finite points.
        let poly = svg
            .lines()
            .find(|l| l.contains("class=\"trajectory\""))
            .expect("polyline");
        assert_eq!(poly.matches(',').count(), 3);

        // y up: the goal at (6, 6) is drawn above the one at (6, -6); x grows to the right.
        let goal_lines: Vec<&str> = svg
            .lines()
            .filter(|l| l.contains("class=\"goal\""))
            .collect();
        let (low, high, right_goal) = (goal_lines[0], goal_lines[1], goal_lines[2]);
        assert!(attr(high, "cy") < attr(low, "cy"));
        assert!(attr(right_goal, "cx") > attr(high, "cx"));
        // Every wall lies inside the canvas.
        let head = svg.lines().next().expect("svg tag");
        let (w, h) = (attr(head, "width"), attr(head, "height"));
        for l in svg.lines().filter(|l| l.contains("class=\"wall\"")) {
            let (x, y) = (attr(l, "x"), attr(l, "y"));
            assert!(x >= 0.0 && y >= 0.0);
            assert!(x + attr(l, "width") <= w + 1e-9 && y + attr(l, "height") <= h + 1e-9);
        }
    }

    #[test]
    fn empty_picture_is_still_valid() {
        let svg = render_svg(&Picture {
            walls: Vec::new(),
            graph: None,
            trajectory: &[],
            goals: &[],
            title: String::new(),
        });
        check_tags(&svg).expect("well formed");
        assert_eq!(svg.matches("class=\"wall\"").count(), 0);
    }

    #[test]
    fn the_tag_checker_rejects_broken_svg() {
        assert!(check_tags("<svg><g></svg>").is_err());
        assert!(check_tags("<svg></svg><svg></svg>").is_err());
        assert!(check_tags("<svg><rect a=\"1/></svg>").is_err());
        assert!(check_tags("<svg><rect/></svg>").is_ok());
    }

    #[test]
    fn chart_has_one_polyline_per_non_empty_series() {
        let svg = line_chart_svg(
            "success <cross>",
            "environment steps",
            "success rate",
            &[
                ("a".into(), vec![(0.0, 0.0), (100.0, 0.5), (200.0, 1.0)]),
                ("b".into(), Vec::new()),
            ],
        );
        check_tags(&svg).expect("well formed");
        assert_eq!(svg.matches("<polyline").count(), 1);
        assert!(svg.contains("success &lt;cross&gt;"));
    }
}
