//! Pages of list RPCs (ListBatches, ListOperations, ListAgents, ListLibraries, ListVideos), so
//! that no listing outgrows a message.
//!
//! Records are listed oldest first by (creation time, id). A page token names the last record
//! of the page before (`<created_ms>.<id>`), so a page never repeats or skips a record that
//! still exists, whatever was created or deleted in between.

use crate::error::ServerError;

/// Records per page when the request asks for none.
pub const DEFAULT_PAGE_SIZE: usize = 100;

/// Most records per page.
pub const MAX_PAGE_SIZE: usize = 1000;

/// Most bytes of the records of one page. The answer then fits `server.max_message_bytes`
/// (at least twice this, see the config's checks) whatever the records hold: a page ends
/// early rather than outgrow it.
pub const MAX_PAGE_BYTES: usize = 512 * 1024;

/// One page of `items` (sorted oldest first by `key`), each made into its answer by `convert`,
/// and the token of the next page (empty on the last one). A page holds at most `page_size`
/// records and [`MAX_PAGE_BYTES`] of them, and at least one.
pub fn page<T, P: prost::Message>(
    items: &[T],
    key: impl Fn(&T) -> (i64, &str),
    page_size: i32,
    page_token: &str,
    convert: impl Fn(&T) -> P,
) -> Result<(Vec<P>, String), ServerError> {
    let size = match usize::try_from(page_size) {
        Ok(0) => DEFAULT_PAGE_SIZE,
        Ok(n) => n.min(MAX_PAGE_SIZE),
        Err(_) => {
            return Err(ServerError::invalid(
                "page_size",
                format!("must be >= 0 (0 means {DEFAULT_PAGE_SIZE}), got {page_size}"),
            ));
        }
    };
    let after = parse_token(page_token)?;
    let rest = items.iter().filter(|item| match &after {
        Some((ms, id)) => key(item) > (*ms, id.as_str()),
        None => true,
    });
    let (mut page, mut bytes, mut last) = (Vec::new(), 0, None);
    for item in rest {
        let answer = convert(item);
        // The field's tag and length prefix: at most 1 + 10 bytes.
        let len = answer.encoded_len() + 11;
        if let Some(last) = last.filter(|_| page.len() == size || bytes + len > MAX_PAGE_BYTES) {
            let (ms, id) = key(last);
            return Ok((page, format!("{ms}.{id}")));
        }
        bytes += len;
        page.push(answer);
        last = Some(item);
    }
    Ok((page, String::new()))
}

fn parse_token(token: &str) -> Result<Option<(i64, String)>, ServerError> {
    if token.is_empty() {
        return Ok(None);
    }
    token
        .split_once('.')
        .and_then(|(ms, id)| Some((ms.parse::<i64>().ok()?, id.to_owned())))
        .filter(|(_, id)| !id.is_empty() && id.len() <= 64)
        .map(Some)
        .ok_or_else(|| {
            ServerError::invalid(
                "page_token",
                "is not a token this server gave; pass the next_page_token of the previous \
                 response, or nothing for the first page",
            )
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn items(n: i64) -> Vec<(i64, String)> {
        (0..n).map(|i| (i / 2, format!("x-{i:02}"))).collect()
    }

    fn key(t: &(i64, String)) -> (i64, &str) {
        (t.0, t.1.as_str())
    }

    fn name(t: &(i64, String)) -> String {
        t.1.clone()
    }

    #[test]
    fn a_page_ends_before_it_outgrows_its_bytes() {
        let third = |_: &(i64, String)| "x".repeat(MAX_PAGE_BYTES / 3);
        let all = items(5);
        let (p, next) = page(&all, key, 0, "", third).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            p.len(),
            2,
            "three thirds and their prefixes are over the budget"
        );
        let (p, next) = page(&all, key, 0, &next, third).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(p.len(), 2);
        let (p, next) = page(&all, key, 0, &next, third).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((p.len(), next.as_str()), (1, ""));
        // A record over the budget on its own still makes a page.
        let huge = |_: &(i64, String)| "y".repeat(MAX_PAGE_BYTES + 1);
        let (p, next) = page(&all, key, 0, "", huge).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(p.len(), 1);
        assert!(!next.is_empty());
    }

    #[test]
    fn pages_cover_every_item_once() {
        let all = items(25);
        let mut seen = Vec::new();
        let mut token = String::new();
        loop {
            let (p, next) = page(&all, key, 10, &token, name).unwrap_or_else(|e| panic!("{e}"));
            assert!(p.len() <= 10);
            seen.extend(p);
            if next.is_empty() {
                break;
            }
            token = next;
        }
        assert_eq!(seen, all.iter().map(name).collect::<Vec<_>>());
        let (p, next) = page(&all, key, 0, "", name).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            (p.len(), next.as_str()),
            (25, ""),
            "default page size fits all"
        );
        let (p, next) = page(&all, key, 25, "", name).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            (p.len(), next.as_str()),
            (25, ""),
            "an exact fit has no next page"
        );
    }

    #[test]
    fn a_deleted_last_item_neither_repeats_nor_skips() {
        let all = items(6);
        let (p, token) = page(&all, key, 3, "", name).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(p.len(), 3);
        let after_delete: Vec<_> = all.iter().filter(|t| t.1 != "x-02").cloned().collect();
        let (p, next) = page(&after_delete, key, 3, &token, name).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(p, all[3..].iter().map(name).collect::<Vec<_>>());
        assert!(next.is_empty());
    }

    #[test]
    fn bad_sizes_and_tokens_name_the_field() {
        for (size, token, field) in [(-1, "", "page_size"), (1, "nonsense", "page_token")] {
            let r = page(&items(3), key, size, token, name);
            assert!(
                matches!(&r, Err(ServerError::InvalidArgument { field: f, .. }) if f == field),
                "{r:?}"
            );
        }
    }
}
