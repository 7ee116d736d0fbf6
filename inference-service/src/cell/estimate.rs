//! What the pipeline publishes for one frame.

use std::sync::Arc;

use pour_proto::v1::HeightEstimate;

/// An estimate as the pipeline makes it: the message, and the id of the
/// model, which every estimate of the cell shares. Shared, the id costs no
/// allocation per estimate; [`Estimate::into_message`] writes it into the
/// message where it leaves the process. The message's fields read through
/// (`Deref`).
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// The message, its `model_id` left empty: the id is the field below.
    pub message: HeightEstimate,
    pub model_id: Arc<str>,
}

impl Estimate {
    /// The whole message, model id included.
    pub fn into_message(self) -> HeightEstimate {
        let mut m = self.message;
        m.model_id = self.model_id.as_ref().to_owned();
        m
    }
}

impl std::ops::Deref for Estimate {
    type Target = HeightEstimate;

    fn deref(&self) -> &HeightEstimate {
        &self.message
    }
}
