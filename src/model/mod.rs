//! burn modules: tensors in, tensors out (DESIGN.md "Code map"). Nothing here knows of Parquet,
//! bags or datasets.
//!
//! burn 0.22 tensors carry their backend at run time (`Tensor<D>` on a `Device`): every module
//! here runs on any device (`Device::flex()` on the CPU, a GPU device behind a cargo feature),
//! and on `device.autodiff()` it trains end to end.
//!
//! - [`vn`]: vector-neuron layers (linear, activation with a learned direction).
//! - [`vn_graph`]: the kNN edge features of the rotation estimator.
//! - [`vn_net`]: the paper's SO(3)-equivariant rotation estimator (encoder, regressor,
//!   Gram–Schmidt).
//! - [`weights`]: weight provenance (SHA-256) and burnpack save / load.
//! - [`vn_estimator`], [`vn_frame`]: the `vn` frame estimator of the canon stage on top of
//!   [`vn_net`] (provisional home: it belongs in `canon::vn`).

pub mod error;
pub mod tensors;
pub mod vn;
pub mod vn_estimator;
pub mod vn_frame;
pub mod vn_graph;
pub mod vn_net;
pub mod weights;

pub use error::ModelError;
pub use vn_estimator::{Precision, VnFrameEstimator};
pub use vn_frame::{VnOutput, frame_of};
pub use vn_net::{VnEstimator, VnEstimatorConfig, gram_schmidt};
