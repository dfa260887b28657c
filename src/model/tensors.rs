//! Host data <-> tensors, with the checks that keep bad input out of the backend.

use burn::tensor::{DType, Device, Element, Int, Tensor, TensorData};

use super::ModelError;

/// A batch of equally sized clouds as a `[B, N, 3]` f32 tensor.
pub fn points_tensor(clouds: &[&[[f32; 3]]], device: &Device) -> Result<Tensor<3>, ModelError> {
    let data = flatten_clouds(clouds)?;
    Ok(Tensor::from_data(data, (device, DType::F32)))
}

/// A batch of equally sized f64 clouds as a `[B, N, 3]` tensor of float type `dtype`.
pub fn points_tensor_f64(
    clouds: &[&[[f64; 3]]],
    device: &Device,
    dtype: DType,
) -> Result<Tensor<3>, ModelError> {
    let data = flatten_clouds(clouds)?;
    Ok(Tensor::from_data(data, (device, dtype)))
}

fn flatten_clouds<E: Element>(clouds: &[&[[E; 3]]]) -> Result<TensorData, ModelError> {
    let b = clouds.len();
    let n = clouds.first().map_or(0, |c| c.len());
    if b == 0 || n == 0 {
        return Err(ModelError::Shape {
            what: "points",
            expected: "[B >= 1, N >= 1, 3]".into(),
            got: vec![b, n, 3],
        });
    }
    if let Some(bad) = clouds.iter().find(|c| c.len() != n) {
        return Err(ModelError::Shape {
            what: "points (every cloud of a batch has the same N)",
            expected: format!("[{b}, {n}, 3]"),
            got: vec![b, bad.len(), 3],
        });
    }
    let mut flat: Vec<E> = Vec::with_capacity(b * n * 3);
    for c in clouds {
        flat.extend(c.iter().flatten());
    }
    Ok(TensorData::new(flat, [b, n, 3]))
}

/// kNN indices of a batch (`neighbors[c]` = cloud c's `N * k` indices, row i = point i's) as a
/// `[B, N, k]` Int tensor; every index is checked against `points`.
pub fn neighbors_tensor(
    neighbors: &[&[u16]],
    points: usize,
    k: usize,
    device: &Device,
) -> Result<Tensor<3, Int>, ModelError> {
    let b = neighbors.len();
    let want = points.checked_mul(k).ok_or_else(|| ModelError::Shape {
        what: "neighbors",
        expected: "N * k within usize".into(),
        got: vec![b, points, k],
    })?;
    if b == 0 || points == 0 || k == 0 {
        return Err(ModelError::Shape {
            what: "neighbors",
            expected: "[B >= 1, N >= 1, k >= 1]".into(),
            got: vec![b, points, k],
        });
    }
    let mut flat: Vec<i32> = Vec::with_capacity(b * want);
    for (cloud, nn) in neighbors.iter().enumerate() {
        if nn.len() != want {
            return Err(ModelError::Shape {
                what: "neighbors (N * k indices per cloud)",
                expected: format!("{want}"),
                got: vec![nn.len()],
            });
        }
        for (pos, &index) in nn.iter().enumerate() {
            if usize::from(index) >= points {
                return Err(ModelError::NeighborIndex {
                    cloud,
                    point: pos / k,
                    slot: pos % k,
                    index,
                    points,
                });
            }
            flat.push(i32::from(index));
        }
    }
    Ok(Tensor::from_data(
        TensorData::new(flat, [b, points, k]),
        device,
    ))
}

/// A float tensor's values, row-major, as f64 (exact for f32 and f64 tensors).
pub fn read_f64<const D: usize>(t: Tensor<D>) -> Result<Vec<f64>, ModelError> {
    t.try_into_data()
        .map_err(|e| ModelError::Data(format!("{e:?}")))?
        .try_into_vec_as::<f64>()
        .map_err(|e| ModelError::Data(format!("{e:?}")))
}

/// A float tensor's values, row-major, as f32.
pub fn read_f32<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>, ModelError> {
    t.try_into_data()
        .map_err(|e| ModelError::Data(format!("{e:?}")))?
        .try_into_vec_as::<f32>()
        .map_err(|e| ModelError::Data(format!("{e:?}")))
}

/// Checks a batch of clouds `[B >= 1, N >= 1, 3]` and its neighbour indices `[B, N, q]`;
/// returns N.
pub fn check_cloud(
    points: &Tensor<3>,
    neighbors: &Tensor<3, Int>,
    q: usize,
) -> Result<usize, ModelError> {
    let [b, n, three] = points.dims();
    if b == 0 || n == 0 || three != 3 {
        return Err(ModelError::Shape {
            what: "points",
            expected: "[B >= 1, N >= 1, 3]".into(),
            got: vec![b, n, three],
        });
    }
    let nd = neighbors.dims();
    if nd != [b, n, q] {
        return Err(ModelError::Shape {
            what: "neighbors",
            expected: format!("[{b}, {n}, {q}]"),
            got: nd.to_vec(),
        });
    }
    Ok(n)
}

/// The features of every point's neighbours: `features` `[B, N, C]`, `neighbors` `[B, N, k]`
/// (indices into the same cloud) -> `[B, N, k, C]`, by one select on the flattened rows
/// `b * N + j`.
pub fn gather_neighbors(features: Tensor<3>, neighbors: Tensor<3, Int>) -> Tensor<4> {
    let [b, n, c] = features.dims();
    let [_, _, k] = neighbors.dims();
    let offsets = Tensor::<1, Int>::arange(0..b as i64, &features.device())
        .mul_scalar(n as i64)
        .reshape([b, 1, 1]);
    let flat = (neighbors + offsets).reshape([b * n * k]);
    features
        .reshape([b * n, c])
        .select(0, flat)
        .reshape([b, n, k, c])
}
