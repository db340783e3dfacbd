//! proto <-> domain conversion and request validation, one module per service, as free
//! functions (the orphan rule forbids `TryFrom` between two foreign types). Every error names
//! the request field.

pub mod environments;
pub mod frames;
pub mod operations;
pub mod videos;

/// Milliseconds since the epoch as a protobuf Timestamp.
pub fn timestamp(ms: i64) -> prost_types::Timestamp {
    prost_types::Timestamp {
        seconds: ms.div_euclid(1000),
        nanos: (ms.rem_euclid(1000) * 1_000_000) as i32,
    }
}

/// Most notes one answer carries: the latest, after a note that counts the rest (the store
/// keeps every one). With [`MAX_TEXT_BYTES`] this bounds what an operation or a batch adds to
/// an answer, however often it was resumed or requeued.
pub const MAX_NOTES: usize = 16;

/// Most bytes of one note or error message in an answer.
pub const MAX_TEXT_BYTES: usize = 1024;

/// `all` notes as an answer carries them (see [`MAX_NOTES`]).
pub fn notes(all: &[String]) -> Vec<String> {
    let skipped = all.len().saturating_sub(MAX_NOTES);
    let earlier = (skipped > 0).then(|| format!("({skipped} earlier notes left out)"));
    earlier
        .into_iter()
        .chain(all[skipped..].iter().map(|n| text(n)))
        .collect()
}

/// `s` cut to at most [`MAX_TEXT_BYTES`] (on a character boundary, marked with "…").
pub fn text(s: &str) -> String {
    if s.len() <= MAX_TEXT_BYTES {
        return s.to_owned();
    }
    let mut end = MAX_TEXT_BYTES - '…'.len_utf8();
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}…", &s[..end])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn notes_and_texts_are_bounded() {
        let long = "é".repeat(MAX_TEXT_BYTES);
        assert!(text(&long).len() <= MAX_TEXT_BYTES);
        assert!(text(&long).ends_with('…'));
        assert_eq!(text("short"), "short");
        let all: Vec<String> = (0..100).map(|i| format!("{i}{long}")).collect();
        let shown = notes(&all);
        assert_eq!(shown.len(), MAX_NOTES + 1);
        assert_eq!(shown[0], "(84 earlier notes left out)");
        assert!(shown[1].starts_with("84"));
        assert!(shown.iter().all(|n| n.len() <= MAX_TEXT_BYTES));
        let few = vec!["a".to_owned(), "b".to_owned()];
        assert_eq!(notes(&few), few);
    }
}
