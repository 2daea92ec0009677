//! Cross-crate integration tests for kisgmm.
