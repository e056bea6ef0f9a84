//! Reports: profiles.json ([`profiles`]) and the terminal dashboard
//! ([`dashboard`]): pure functions from an [`crate::analysis::Report`] to
//! strings or JSON values; writing them out is the binary's business.

pub mod dashboard;
pub mod plot;
pub mod profiles;

pub use dashboard::{dashboard, log_line};
pub use profiles::profiles_json;
