//! Rapier3d simulations of CALVIN-like scenes A-D that implement the kisgmm environment contract.
//!
//! The scenes land with the simulation issue; this crate exists now so the dependency rule
//! (sims depends on core and robots) holds from the start.
