//! The live iceoryx2 subscriber (in progress).
