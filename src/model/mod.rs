//! burn modules: tensors in, tensors out (ARCHITECTURE.md "Code map"). Nothing here knows of Parquet,
//! bags, datasets or point-cloud frames: the canon stage's `vn` frame estimator, which feeds
//! clouds and kNN into the network and makes frames of its output, is `canon::vn`.
//!
//! burn 0.22 tensors carry their backend at run time (`Tensor<D>` on a `Device`): every module
//! here runs on any device (`Device::flex()` on the CPU, a GPU device behind a cargo feature),
//! and on `device.autodiff()` it trains end to end.
//!
//! - [`vn`]: vector-neuron layers (linear, activation with a learned direction).
//! - [`vn_graph`]: the kNN edge features of the rotation estimator.
//! - [`vn_net`]: the paper's SO(3)-equivariant rotation estimator (encoder, regressor,
//!   Gram–Schmidt); the trainer's learned rotation uses it too.
//! - [`learned`]: `rotation = "learned"`: raw inputs and targets expressed in the VN's frame.
//! - [`encoder`]: the aggregation encoder of the canonical cloud and the state MLP.
//! - [`unet`]: the official `ConditionalUnet1D` noise-prediction network.
//! - [`device`]: the device by name (`cpu`, `cuda[:N]`, `wgpu`; GPUs behind cargo features).
//! - [`ddim`]: the DDIM noise scheduler (diffusers 0.11.1 or current `step`).
//! - [`schedule`]: the EMA decay and the warm-up + cosine LR factor.
//! - [`vn_torch`]: the official VN parameter names and shapes, and loading them.
//! - [`tensors`]: host data <-> tensors, with the shape checks.
//! - [`weights`]: weight provenance (SHA-256) and burnpack save / load.

pub mod ddim;
pub mod device;
pub mod encoder;
pub mod error;
pub mod flow;
pub mod learned;
pub mod policy_net;
pub mod schedule;
pub mod tensors;
pub mod unet;
pub mod vn;
pub mod vn_graph;
pub mod vn_net;
pub mod vn_torch;
pub mod weights;

pub use error::ModelError;
pub use vn_net::{VnEstimator, VnEstimatorConfig, gram_schmidt};
