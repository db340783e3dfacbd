//! Pages of list RPCs (ListBatches, ListOperations), so that no listing outgrows a message.
//!
//! Records are listed oldest first by (creation time, id). A page token names the last record
//! of the page before (`<created_ms>.<id>`), so a page never repeats or skips a record that
//! still exists, whatever was created or deleted in between.

use crate::error::ServerError;

/// Records per page when the request asks for none.
pub const DEFAULT_PAGE_SIZE: usize = 100;

/// Most records per page.
pub const MAX_PAGE_SIZE: usize = 1000;

/// One page of `items` (sorted oldest first by `key`) and the token of the next page (empty on
/// the last one).
pub fn page<T>(
    items: Vec<T>,
    key: impl Fn(&T) -> (i64, &str),
    page_size: i32,
    page_token: &str,
) -> Result<(Vec<T>, String), ServerError> {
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
    let mut rest = items.into_iter().filter(|item| match &after {
        Some((ms, id)) => {
            let (m, i) = key(item);
            (m, i) > (*ms, id.as_str())
        }
        None => true,
    });
    let page: Vec<T> = rest.by_ref().take(size).collect();
    let next = match (rest.next(), page.last()) {
        (Some(_), Some(last)) => {
            let (ms, id) = key(last);
            format!("{ms}.{id}")
        }
        _ => String::new(),
    };
    Ok((page, next))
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

    #[test]
    fn pages_cover_every_item_once() {
        let all = items(25);
        let mut seen = Vec::new();
        let mut token = String::new();
        loop {
            let (p, next) = page(all.clone(), key, 10, &token).unwrap_or_else(|e| panic!("{e}"));
            assert!(p.len() <= 10);
            seen.extend(p);
            if next.is_empty() {
                break;
            }
            token = next;
        }
        assert_eq!(seen, all);
        let (p, next) = page(all.clone(), key, 0, "").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            (p.len(), next.as_str()),
            (25, ""),
            "default page size fits all"
        );
        let (p, next) = page(all.clone(), key, 25, "").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            (p.len(), next.as_str()),
            (25, ""),
            "an exact fit has no next page"
        );
    }

    #[test]
    fn a_deleted_last_item_neither_repeats_nor_skips() {
        let all = items(6);
        let (p, token) = page(all.clone(), key, 3, "").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(p.len(), 3);
        let after_delete: Vec<_> = all.iter().filter(|t| t.1 != "x-02").cloned().collect();
        let (p, next) = page(after_delete, key, 3, &token).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(p, all[3..].to_vec());
        assert!(next.is_empty());
    }

    #[test]
    fn bad_sizes_and_tokens_name_the_field() {
        for (size, token, field) in [(-1, "", "page_size"), (1, "nonsense", "page_token")] {
            let r = page(items(3), key, size, token);
            assert!(
                matches!(&r, Err(ServerError::InvalidArgument { field: f, .. }) if f == field),
                "{r:?}"
            );
        }
    }
}
