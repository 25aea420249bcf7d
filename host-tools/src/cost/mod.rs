//! The learned cost-to-go T̂ on the host: labelled pairs from the shipped
//! policy's own rollouts ([`data`]), the regressor's training ([`fit`]),
//! writing it into a model blob ([`fit::attach`]) and its evaluation against
//! the NLP references ([`eval`]). Inference is s3f-core's
//! (`s3f_core::cost`), the code a planner runs.

pub mod data;
pub mod eval;
pub mod fit;

/// Labels are the times of the policy's steering as S3F-RRT* steers:
/// the model's rollout settings under `SteerSettings::for_planner` with the
/// planner's `r_error` (its reward bonus inside 0.9 `r_error`), the
/// runtime defaults (bounds, symmetric images, corrections), but the
/// model's whole horizon rather than the planner's step cap, so that an
/// estimate can tell "far" from "unreachable". A pair is reached when the
/// rollout ends within `r_error` of its goal, as the planner keeps an edge.
pub fn label_settings(
    model: s3f_core::steer::SteerSettings,
    r_error: s3f_core::Real,
) -> s3f_core::steer::SteerSettings {
    crate::steering::Options::default().apply(model.for_planner(r_error, model.steps))
}
