//! What the dashboard may say of a cell's air column. Before the flow is
//! established the model's number is a guess without a stated uncertainty,
//! and a number beyond the container (below its bottom, above its rim)
//! cannot be true: the operator is told what is known instead.

use pour_proto::v1::{HeightEstimate, PourState};
use serde::Serialize;
use utoipa::ToSchema;

/// How long without an estimate before a cell's reading is stale.
pub const STALE_ESTIMATE_NS: i64 = 1_000_000_000;

/// What the air-column reading is.
#[derive(Debug, Clone, Copy, Serialize, ToSchema, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Reading {
    /// Nothing heard from the service yet.
    NoEstimate,
    /// A pour is armed or running and the flow is not established: the
    /// estimate is a guess.
    WaitingForFlow,
    /// No pour and no flow: the estimate is a guess.
    NoFlow,
    /// The estimate says the container is empty (air column beyond its height).
    Empty,
    /// The estimate says the container is full (no air column left).
    Full,
    /// A height worth showing, with its uncertainty.
    Height,
}

/// The reading of estimate `e` in a cell in `state` whose container is
/// `height_mm` tall (when known).
pub fn reading(
    e: Option<&HeightEstimate>,
    state: Option<PourState>,
    height_mm: Option<f32>,
) -> Reading {
    let Some(e) = e else {
        return Reading::NoEstimate;
    };
    let established = e.weights.is_some() && e.sigma_mm > 0.0;
    if !established || !e.h_air_smoothed_mm.is_finite() {
        let pouring = matches!(
            state,
            Some(PourState::Armed | PourState::Pouring | PourState::Stopping)
        );
        return if pouring {
            Reading::WaitingForFlow
        } else {
            Reading::NoFlow
        };
    }
    match height_mm {
        Some(h) if e.h_air_smoothed_mm >= h => Reading::Empty,
        _ if e.h_air_smoothed_mm <= 0.0 => Reading::Full,
        _ => Reading::Height,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pour_proto::v1::SourceWeights;

    fn est(h: f32, established: bool) -> HeightEstimate {
        HeightEstimate {
            h_air_smoothed_mm: h,
            sigma_mm: if established { 1.5 } else { 0.0 },
            weights: established.then(SourceWeights::default),
            ..HeightEstimate::default()
        }
    }

    #[test]
    fn a_guess_is_never_shown_as_a_height() {
        let pouring = Some(PourState::Pouring);
        // The mug, 99 mm tall, whose guess before the flow read 122.4 mm.
        assert_eq!(
            reading(Some(&est(122.4, false)), pouring, Some(99.0)),
            Reading::WaitingForFlow
        );
        assert_eq!(
            reading(Some(&est(60.0, false)), Some(PourState::Idle), Some(99.0)),
            Reading::NoFlow
        );
        assert_eq!(reading(None, pouring, Some(99.0)), Reading::NoEstimate);
    }

    #[test]
    fn beyond_the_container_it_says_empty_or_full() {
        let pouring = Some(PourState::Pouring);
        assert_eq!(
            reading(Some(&est(122.4, true)), pouring, Some(99.0)),
            Reading::Empty
        );
        assert_eq!(
            reading(Some(&est(-3.0, true)), pouring, Some(99.0)),
            Reading::Full
        );
        assert_eq!(
            reading(Some(&est(40.0, true)), pouring, Some(99.0)),
            Reading::Height
        );
        assert_eq!(
            reading(Some(&est(140.0, true)), pouring, None),
            Reading::Height,
            "height unknown"
        );
    }
}
