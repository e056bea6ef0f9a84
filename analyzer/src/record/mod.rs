//! MCAP recording and replay (in progress).
