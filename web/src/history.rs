//! Pour history from several inference workers, merged. Sans-IO.
//!
//! Every worker of a site keeps every pour record (they copy each other's),
//! but one that started late lacks the older ones and a row's `id` is local
//! to its log: the gateway asks all of them and keeps each pour once, by
//! (cell, pour id, start).

use serde_json::Value;

/// Merges the JSON replies of the workers' `pours` queryables: rows newest
/// first, each pour once, at most `limit`. A reply that is an error object
/// is passed on only if no worker gave rows.
pub fn merge(replies: Vec<Value>, limit: usize) -> Option<Value> {
    let mut rows = Vec::new();
    let mut error = None;
    let mut any_rows = false;
    for reply in replies {
        match reply {
            Value::Array(r) => {
                any_rows = true;
                rows.extend(r);
            }
            other => error = error.or(Some(other)),
        }
    }
    if !any_rows {
        return error;
    }
    let key = |r: &Value| {
        (
            r.get("cell")
                .and_then(Value::as_str)
                .unwrap_or("")
                .to_owned(),
            r.get("pour_id").and_then(Value::as_u64).unwrap_or(0),
            r.get("started_ns").and_then(Value::as_i64).unwrap_or(0),
        )
    };
    let ended = |r: &Value| r.get("ended_ns").and_then(Value::as_i64).unwrap_or(0);
    rows.sort_by(|a, b| ended(b).cmp(&ended(a)).then_with(|| key(a).cmp(&key(b))));
    let mut seen = std::collections::HashSet::new();
    rows.retain(|r| seen.insert(key(r)));
    rows.truncate(limit);
    Some(Value::Array(rows))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn row(id: i64, cell: &str, pour_id: u64, ended_ns: i64) -> Value {
        json!({"id": id, "cell": cell, "pour_id": pour_id, "started_ns": ended_ns - 10, "ended_ns": ended_ns})
    }

    #[test]
    fn pours_from_several_workers_are_kept_once_newest_first() {
        let a = json!([row(2, "s/c1", 2, 300), row(1, "s/c1", 1, 100)]);
        // A worker that started late knows only the newest, under its own id.
        let b = json!([row(1, "s/c1", 2, 300), row(9, "s/c2", 1, 200)]);
        let merged = merge(vec![a, b], 10).unwrap();
        let got: Vec<(String, u64)> = merged
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                (
                    r["cell"].as_str().unwrap().into(),
                    r["pour_id"].as_u64().unwrap(),
                )
            })
            .collect();
        assert_eq!(
            got,
            [("s/c1".into(), 2), ("s/c2".into(), 1), ("s/c1".into(), 1)]
        );
        let two = merge(vec![merged], 2).unwrap();
        assert_eq!(two.as_array().unwrap().len(), 2);
    }

    #[test]
    fn an_error_shows_only_when_no_worker_gave_rows() {
        let err = json!({"error": "bad cell"});
        assert_eq!(merge(vec![err.clone()], 5), Some(err.clone()));
        assert_eq!(merge(vec![err, json!([])], 5), Some(json!([])));
        assert_eq!(merge(vec![], 5), None);
    }
}
