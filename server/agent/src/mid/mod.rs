//! Mid level (paper §2.3): how each behaviour moves the ant, and which to run next.
//!
//! - [`environment`] — the seams the levels above are generic over: what is stepped
//!   ([`Environment`](crate::Environment)) and what is commanded
//!   ([`BehaviourPolicies`](crate::BehaviourPolicies)).
//! - [`dynamics`] — one model per behaviour predicting the L-step change of s^m.
//! - [`mpc`] — behaviour-sequence MPC over those models.
//! - [`navigation`] — plan, run one step of the chosen behaviour, replan.

pub mod dynamics;
pub mod environment;
pub mod mpc;
pub mod navigation;
