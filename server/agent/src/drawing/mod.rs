//! Pictures and tables without a plotting dependency: SVG of arenas, graphs and trajectories
//! ([`svg`]), and learning curves as CSV and line charts ([`curves`]).

pub mod curves;
pub mod svg;
