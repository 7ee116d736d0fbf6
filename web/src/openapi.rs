//! The refusals that the router's layers, not the handlers, give: added to
//! every operation of the OpenAPI document, so that a client (or a fuzzer)
//! finds each status it can meet documented.

use utoipa::Modify;
use utoipa::openapi::content::ContentBuilder;
use utoipa::openapi::path::Operation;
use utoipa::openapi::response::ResponseBuilder;
use utoipa::openapi::{OpenApi, Ref, RefOr};

/// Every operation: a bad path value, a bad bearer or session, a handler
/// past its timeout, an address refused for its bad tokens.
const EVERY: [(&str, &str); 4] = [
    ("400", "a path or query value that is not valid"),
    ("401", "a bearer token or session that is not valid"),
    ("408", "the request took longer than the gateway allows"),
    (
        "429",
        "too many bad tokens from this address, or too many changes",
    ),
];

/// Changes too: from another origin's page, a body too large or not JSON,
/// a body that does not say what the call needs.
const CHANGES: [(&str, &str); 4] = [
    (
        "403",
        "a change from another origin's page, or without the operator role",
    ),
    ("413", "a request body larger than the gateway accepts"),
    ("415", "a body that is not application/json"),
    ("422", "a JSON body that does not say what the call needs"),
];

/// Operations on one cell or container: no such one.
const ONE: [(&str, &str); 1] = [("404", "no such cell or container")];

/// Live event streams: beyond the cap.
const STREAMS: [(&str, &str); 1] = [("503", "as many live event streams as the gateway serves")];

#[derive(Debug)]
pub struct LayerRefusals;

fn add(op: &mut Operation, refusals: &[(&str, &str)]) {
    for (status, why) in refusals {
        let body = ContentBuilder::new()
            .schema(Some(RefOr::Ref(Ref::from_schema_name("ErrorBody"))))
            .build();
        let response = ResponseBuilder::new()
            .description(*why)
            .content("application/json", body)
            .build();
        op.responses
            .responses
            .entry((*status).to_owned())
            .or_insert(RefOr::T(response));
    }
}

impl Modify for LayerRefusals {
    fn modify(&self, openapi: &mut OpenApi) {
        for (path, item) in &mut openapi.paths.paths {
            let one = path.contains('{');
            let reads = [&mut item.get];
            let changes = [&mut item.put, &mut item.post, &mut item.delete];
            for (op, change) in reads
                .into_iter()
                .map(|o| (o, false))
                .chain(changes.into_iter().map(|o| (o, true)))
            {
                let Some(op) = op.as_mut() else { continue };
                add(op, &EVERY);
                if change {
                    add(op, &CHANGES);
                }
                if one {
                    add(op, &ONE);
                }
                if path.ends_with("/events") {
                    add(op, &STREAMS);
                }
            }
        }
    }
}
