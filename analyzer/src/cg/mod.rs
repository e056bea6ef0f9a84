//! Coarse-graining of frames into y-profiles (SPEC §6).
