//! Ids that would change the meaning of a key expression are refused with an
//! error naming what is wrong; well-formed keys parse into what they name.

use pour_proto::keys::{self, CellId, IdKind, Key, KeyError, Stream};

#[test]
fn wildcard_and_separator_ids_are_rejected() {
    for bad in ["*", "**", "cell*", "a/b", "$x", "c#1", "why?", "@admin"] {
        let err = CellId::new("lab", bad).unwrap_err();
        assert!(
            matches!(
                err,
                KeyError::Forbidden {
                    kind: IdKind::Cell,
                    ..
                }
            ),
            "{bad:?} gave {err:?}"
        );
        assert!(err.to_string().contains("may not contain"), "{err}");
        assert!(CellId::new(bad, "cell").is_err(), "site {bad:?} accepted");
    }
}

#[test]
fn empty_long_and_unprintable_ids_are_rejected() {
    assert_eq!(
        CellId::new("", "c").unwrap_err(),
        KeyError::Empty { kind: IdKind::Site }
    );
    let long = "x".repeat(keys::MAX_ID_LEN + 1);
    assert!(matches!(
        CellId::new("lab", &long),
        Err(KeyError::TooLong { .. })
    ));
    for bad in ["a b", "tab\t", "nl\n", "nul\0", "bell\u{7}"] {
        let err = CellId::new("lab", bad).unwrap_err();
        assert!(
            matches!(err, KeyError::NonPrintable { .. }),
            "{bad:?} gave {err:?}"
        );
    }
    assert!(matches!(
        CellId::new("lab", "_workers"),
        Err(KeyError::Reserved { .. })
    ));
}

#[test]
fn agent_ids_are_validated_too() {
    let cell = CellId::new("lab", "c1").unwrap();
    assert!(cell.liveliness("*").is_err());
    assert!(cell.liveliness("").is_err());
    assert!(keys::stream_of_all_cells(Some("l*b"), Stream::Ft).is_err());
}

#[test]
fn ordinary_ids_are_accepted() {
    for ok in ["cell-1", "C_2", "site.eu", "zelle-ü", "42"] {
        CellId::new(ok, ok).unwrap_or_else(|e| panic!("{ok:?}: {e}"));
    }
}

#[test]
fn parse_refuses_foreign_wildcard_and_unknown_keys() {
    assert!(matches!(
        keys::parse("other/v1/lab/c1/audio"),
        Err(KeyError::NotOurs { .. })
    ));
    assert!(matches!(
        keys::parse("pour/v2/lab/c1/audio"),
        Err(KeyError::NotOurs { .. })
    ));
    assert!(matches!(
        keys::parse("pour/v1/lab/*/cmd"),
        Err(KeyError::Forbidden { .. })
    ));
    assert!(matches!(
        keys::parse("pour/v1/lab//audio"),
        Err(KeyError::Empty { .. })
    ));
    assert!(matches!(
        keys::parse("pour/v1/lab/c1/video"),
        Err(KeyError::UnknownSuffix { .. })
    ));
    assert!(matches!(
        keys::parse("pour/v1/lab/c1/est"),
        Err(KeyError::UnknownSuffix { .. })
    ));
    assert!(keys::parse("pour/v1/lab/c1/alive/").is_err());
    assert!(keys::parse("pour/v1/lab/c1/alive/a/b").is_err());
}

#[test]
fn parse_names_the_cell_and_stream() {
    let key = keys::parse("pour/v1/lab/c1/est/height").unwrap();
    let cell = CellId::new("lab", "c1").unwrap();
    assert_eq!(
        key,
        Key::Stream {
            cell,
            stream: Stream::EstHeight
        }
    );
}
