//! How a command's result is shown. Every command builds a value that implements [`Render`]
//! (a proto message itself, or a thin view of one) and hands it to [`show`], which writes the
//! human form (text and tables) or, with `--json`, exactly one JSON document.

mod agent;
mod batch;
mod env;
mod library;
mod operation;

use serde_json::Value;

pub use agent::{GraphView, NavigationView};
pub use batch::{Report, counts_line};
pub use env::Steps;

use crate::table::{Align, Table};

/// How a command's result is shown: text and tables for people, JSON for scripts (`--json`).
pub trait Render {
    /// The human form, written with `outln!`/`out!`.
    fn human(&self);
    /// The `--json` form.
    fn json(&self) -> Value;
}

/// Writes `r` in the mode the command line asked for.
pub fn show(r: &impl Render, as_json: bool) {
    if as_json {
        // Compact: step outputs can be large.
        outln!("{}", r.json());
    } else {
        r.human();
    }
}

/// A result that people see as one line (an id, `deleted ID`) and scripts as a JSON document.
pub struct Line(pub String, pub Value);

impl Render for Line {
    fn human(&self) {
        outln!("{}", self.0);
    }

    fn json(&self) -> Value {
        self.1.clone()
    }
}

/// What `hrl ... list` shows of one kind of item: a table row each, or a JSON list.
pub trait Listed {
    /// The key of the JSON list (`{"libraries": [...]}`), also the word of `no libraries`.
    const KEY: &'static str;
    /// Whether an empty list reads `no KEY` (else it is the bare table header).
    const SAYS_NONE: bool = true;
    /// The table's columns.
    const COLUMNS: &'static [(&'static str, Align)];
    /// One item's cells.
    fn row(&self) -> Vec<String>;
    /// One item as JSON.
    fn item_json(&self) -> Value;
}

/// The result of a list command.
pub struct List<'a, T>(pub &'a [T]);

impl<T: Listed> Render for List<'_, T> {
    fn human(&self) {
        if self.0.is_empty() && T::SAYS_NONE {
            outln!("no {}", T::KEY);
        } else {
            Table::of(T::COLUMNS, self.0, T::row).print();
        }
    }

    fn json(&self) -> Value {
        let list = self.0.iter().map(T::item_json).collect();
        Value::Object(
            [(T::KEY.to_owned(), Value::Array(list))]
                .into_iter()
                .collect(),
        )
    }
}

/// A time for tables (`2026-01-31 12:00:00`; empty when unset).
pub fn table_time(t: Option<&prost_types::Timestamp>) -> String {
    t.map_or_else(String::new, |t| {
        hrl_client::json::rfc3339(t)
            .get(..19)
            .unwrap_or_default()
            .replace('T', " ")
    })
}

/// An optional number with `places` decimals, `-` when absent.
pub fn or_dash(v: Option<f64>, places: usize) -> String {
    v.map_or_else(|| "-".to_owned(), |v| format!("{v:.places$}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrl_client::proto;

    #[test]
    fn lists_are_one_keyed_json_object() {
        let envs = [proto::Environment {
            id: "env-1".into(),
            ..Default::default()
        }];
        let v = List(&envs).json();
        assert_eq!(v["environments"][0]["id"], "env-1");
        assert_eq!(v.as_object().map(serde_json::Map::len), Some(1));
        assert_eq!(
            List::<proto::BuiltinArena>(&[]).json(),
            serde_json::json!({ "arenas": [] })
        );
    }

    #[test]
    fn table_times_and_dashes() {
        let t = prost_types::Timestamp {
            seconds: 951_782_400,
            nanos: 250_000_000,
        };
        assert_eq!(table_time(Some(&t)), "2000-02-29 00:00:00");
        assert_eq!(table_time(None), "");
        assert_eq!(or_dash(Some(1.23456), 3), "1.235");
        assert_eq!(or_dash(None, 2), "-");
    }
}
