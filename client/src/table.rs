//! A minimal plain-text table for the CLI's human-readable output.

/// Column alignment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Align {
    Left,
    Right,
}

/// Rows of cells under a header, padded to the widest cell of each column.
#[derive(Debug)]
pub struct Table {
    header: Vec<String>,
    align: Vec<Align>,
    rows: Vec<Vec<String>>,
}

impl Table {
    /// A table with these columns: header and alignment of each.
    pub fn new(columns: &[(&str, Align)]) -> Self {
        Self {
            header: columns.iter().map(|(h, _)| (*h).to_owned()).collect(),
            align: columns.iter().map(|(_, a)| *a).collect(),
            rows: Vec::new(),
        }
    }

    /// A table of `rows`, each turned into its cells by `cells`.
    pub fn of<T>(columns: &[(&str, Align)], rows: &[T], cells: impl Fn(&T) -> Vec<String>) -> Self {
        let mut t = Self::new(columns);
        for r in rows {
            t.row(cells(r));
        }
        t
    }

    /// Appends one row; missing cells print empty, extra cells are dropped. Control
    /// characters in a cell (a name stored before the server refused them) are printed
    /// escaped, so that no cell can move the cursor, retitle the terminal or forge a line.
    pub fn row(&mut self, cells: Vec<String>) {
        self.rows
            .push(cells.into_iter().map(|c| escape_controls(&c)).collect());
    }

    /// Writes the table to stdout.
    pub fn print(&self) {
        out!("{}", self.render());
    }

    /// The table as text, one line per row, each ending with a newline.
    pub fn render(&self) -> String {
        let n = self.header.len();
        let mut width: Vec<usize> = self.header.iter().map(|h| h.chars().count()).collect();
        for r in &self.rows {
            for (i, c) in r.iter().take(n).enumerate() {
                width[i] = width[i].max(c.chars().count());
            }
        }
        let mut out = String::new();
        let mut line = |cells: &[String]| {
            let mut s = String::new();
            for (i, w) in width.iter().enumerate() {
                let cell = cells.get(i).map(String::as_str).unwrap_or("");
                let pad = w.saturating_sub(cell.chars().count());
                if i > 0 {
                    s.push_str("  ");
                }
                match self.align[i] {
                    Align::Left => {
                        s.push_str(cell);
                        // No trailing spaces after the last column.
                        if i + 1 < n {
                            s.extend(std::iter::repeat_n(' ', pad));
                        }
                    }
                    Align::Right => {
                        s.extend(std::iter::repeat_n(' ', pad));
                        s.push_str(cell);
                    }
                }
            }
            out.push_str(s.trim_end());
            out.push('\n');
        };
        line(&self.header);
        for r in &self.rows {
            line(r);
        }
        out
    }
}

/// `text` with every control character replaced by its Rust escape (`\u{1b}`, `\n`).
pub fn escape_controls(text: &str) -> String {
    if !text.chars().any(char::is_control) {
        return text.to_owned();
    }
    text.chars()
        .map(|c| {
            if c.is_control() {
                c.escape_default().to_string()
            } else {
                c.to_string()
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pads_columns() {
        let mut t = Table::new(&[("ID", Align::Left), ("N", Align::Right)]);
        t.row(vec!["abc".into(), "1".into()]);
        t.row(vec!["d".into(), "100".into()]);
        assert_eq!(t.render(), "ID     N\nabc    1\nd    100\n");
    }

    #[test]
    fn control_characters_print_escaped() {
        let mut t = Table::new(&[("NAME", Align::Left)]);
        t.row(vec!["evil\u{1b}]0;owned\u{7}\nforged".into()]);
        let out = t.render();
        assert_eq!(out, "NAME\nevil\\u{1b}]0;owned\\u{7}\\nforged\n");
        assert!(!out.chars().any(|c| c.is_control() && c != '\n'), "{out:?}");
    }
}
