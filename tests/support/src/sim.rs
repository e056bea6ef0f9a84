//! (filled by the restructure)
