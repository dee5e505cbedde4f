//! D2AH-PPO trainer library: fast CPU kernels, the policy network, ONNX export and the
//! training-step benchmark.
#![forbid(unsafe_code)]
pub mod bench;
pub mod demos;
pub mod envs;
pub mod kernels;
pub mod metrics;
pub mod onnx;
pub mod policy;
pub mod ppo;
pub mod rng;
pub mod saliency;
pub mod train;
