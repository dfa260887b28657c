//! Weight provenance and persistence.
//!
//! - [`weights_sha256`]: a hash of the parameter values (not of a file), recorded in the
//!   dataset metadata next to the estimator's name: parameters in visit order, each as its
//!   module path, rank, dims and values as f32 little-endian (so an f64 copy of f32 weights
//!   hashes like the f32 original). Parameter ids (random per process)
//!   are not hashed, so the same weights give the same hash however they were made.
//! - save / load: burn's own record ([`burn::store::ModuleRecord`], the burnpack format), the
//!   record the trainer's checkpoints hold.

use std::path::Path;

use burn::module::{Module, ModuleVisitor, Param};
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Tensor};
use sha2::{Digest, Sha256};

use super::ModelError;

/// Hex SHA-256 of a module's float parameters (see the module docs for what is hashed).
pub fn weights_sha256<M: Module>(module: &M) -> Result<String, ModelError> {
    let mut v = Hasher {
        path: Vec::new(),
        sha: Sha256::new(),
        error: None,
    };
    v.sha.update(b"canopy-weights-v1\0");
    module.visit(&mut v);
    if let Some(e) = v.error {
        return Err(e);
    }
    Ok(crate::hex::encode(&v.sha.finalize()))
}

struct Hasher {
    path: Vec<String>,
    sha: Sha256,
    error: Option<ModelError>,
}

impl ModuleVisitor for Hasher {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if self.error.is_some() {
            return;
        }
        let tensor = param.val();
        let dims = tensor.dims();
        match super::tensors::read_f32(tensor) {
            Ok(values) => {
                self.sha.update(self.path.join(".").as_bytes());
                self.sha.update([0u8]);
                self.sha.update((D as u64).to_le_bytes());
                for d in dims {
                    self.sha.update((d as u64).to_le_bytes());
                }
                for x in values {
                    self.sha.update(x.to_le_bytes());
                }
            }
            Err(e) => self.error = Some(e),
        }
    }
}

/// The module's weights as burnpack bytes.
pub fn to_bytes<M: Module>(module: &M) -> Result<Vec<u8>, ModelError> {
    module
        .clone()
        .into_record()
        .into_bytes()
        .map(|b| b.to_vec())
        .map_err(|e| weights_error("<memory>", e))
}

/// `module` with the weights of burnpack `bytes` (shapes and names checked; values cast to the
/// module's float dtype).
pub fn from_bytes<M: Module>(module: M, bytes: &[u8]) -> Result<M, ModelError> {
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes.to_vec()))
        .map_err(|e| weights_error("<memory>", e))?
        .cast_to_module_dtype();
    module
        .try_load_record(record)
        .map_err(|e| weights_error("<memory>", e))
}

/// Writes the weights to `path` (burnpack), through a temporary file renamed when complete.
pub fn save_file<M: Module>(module: &M, path: &Path) -> Result<(), ModelError> {
    let shown = path.display().to_string();
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    module
        .clone()
        .into_record()
        .save(&tmp)
        .map_err(|e| weights_error(&shown, e))?;
    std::fs::rename(&tmp, path).map_err(|e| weights_error(&shown, e))
}

/// `module` with the weights of the burnpack file `path` (shapes and names checked; values cast
/// to the module's float dtype).
pub fn load_file<M: Module>(module: M, path: &Path) -> Result<M, ModelError> {
    let shown = path.display().to_string();
    let record = ModuleRecord::load(path)
        .map_err(|e| weights_error(&shown, e))?
        .cast_to_module_dtype();
    module
        .try_load_record(record)
        .map_err(|e| weights_error(&shown, e))
}

fn weights_error(path: &str, e: impl std::fmt::Display) -> ModelError {
    ModelError::Weights {
        path: path.to_string(),
        message: e.to_string(),
    }
}
