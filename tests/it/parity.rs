//! The official Canonical Policy code's per-module outputs (`tests/parity/`, made by
//! `tests/parity/make_fixture.py` from the official repository) and the closed-form weights both
//! sides set (`tests/parity/README.md`, "The weight formula"). Model parity tests read their
//! inputs and expected outputs here; this module's own tests check the reader and the formula.

use std::sync::OnceLock;

use serde_json::Value;
use sha2::{Digest, Sha256};

use crate::support::repo;

/// `tests/parity/fixture.json` and `fixture.bin`, read once per test process.
pub struct Fixture {
    doc: Value,
    bin: Vec<u8>,
}

/// The fixture (panics with the path if it is missing or damaged: a test input).
pub fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let json = repo("tests/parity/fixture.json");
        let doc: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let bin = std::fs::read(repo("tests/parity/fixture.bin")).unwrap();
        let want = doc["bin"]["sha256"].as_str().unwrap();
        let got: String = Sha256::digest(&bin)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        assert_eq!(
            got, want,
            "tests/parity/fixture.bin does not match fixture.json"
        );
        Fixture { doc, bin }
    })
}

/// One array of the fixture: its shape and values (f32 and i64 widened to f64).
#[derive(Debug, Clone)]
pub struct Array {
    pub shape: Vec<usize>,
    pub values: Vec<f64>,
}

impl Fixture {
    /// The JSON document (cases, configs, parameter lists, counts).
    pub fn doc(&self) -> &Value {
        &self.doc
    }

    /// A case's record (`encoder`, `state_mlp`, `unet`, `vn`, `scheduler`, `ema`).
    pub fn case(&self, name: &str) -> &Value {
        let c = &self.doc["cases"][name];
        assert!(c.is_object(), "no case {name} in the fixture");
        c
    }

    /// The array named `name` in `arrays` (e.g. `encoder.out`).
    pub fn array(&self, name: &str) -> Array {
        let a = &self.doc["arrays"][name];
        assert!(a.is_object(), "no array {name} in the fixture");
        let shape: Vec<usize> = dims(&a["shape"]);
        let n: usize = shape.iter().product();
        let off = a["offset"].as_u64().unwrap() as usize;
        let values = match a["dtype"].as_str().unwrap() {
            "f32" => self.bin[off..off + 4 * n]
                .chunks_exact(4)
                .map(|c| f64::from(f32::from_le_bytes(c.try_into().unwrap())))
                .collect(),
            "f64" => self.bin[off..off + 8 * n]
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                .collect(),
            "i64" => self.bin[off..off + 8 * n]
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().unwrap()) as f64)
                .collect(),
            other => panic!("array {name}: dtype {other}"),
        };
        Array { shape, values }
    }

    /// The array a case names under `inputs`, `outputs` or `intermediates`.
    pub fn case_array(&self, case: &str, group: &str, key: &str) -> Array {
        let name = self.case(case)[group][key]
            .as_str()
            .unwrap_or_else(|| panic!("case {case} has no {group}.{key}"));
        self.array(name)
    }

    /// A case's parameters: (full PyTorch state_dict name, PyTorch shape), in the official order.
    pub fn params(&self, case: &str) -> Vec<(String, Vec<usize>)> {
        self.case(case)["params"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| {
                let name = p[0].as_str().unwrap().to_string();
                let shape = dims(&p[1]);
                (name, shape)
            })
            .collect()
    }
}

/// A JSON list of sizes.
fn dims(v: &Value) -> Vec<usize> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|d| d.as_u64().unwrap() as usize)
        .collect()
}

fn fnv1a64(name: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The splitmix-style mix of the name's hash and the element index, as a value in [-1, 1).
fn unit(h: u64, i: u64) -> f64 {
    let x = h.wrapping_add((i + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let mut z = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^= z >> 31;
    2.0 * ((z >> 11) as f64 * (1.0 / (1u64 << 53) as f64)) - 1.0
}

/// Element `i` (row-major in the PyTorch layout) of the parameter `name` of PyTorch shape
/// `shape`, in f64 (round to f32 once for the f32 modules).
pub fn weight_value(name: &str, shape: &[usize], i: usize) -> f64 {
    let s = unit(fnv1a64(name), i as u64);
    let numel: usize = shape.iter().product();
    if name.ends_with("affine_alpha") || (shape.len() == 1 && name.ends_with(".weight")) {
        1.0 + 0.25 * s
    } else if name.ends_with("affine_beta") || name.ends_with(".bias") {
        0.1 * s
    } else {
        s * (3.0 / (numel / shape[0]) as f64).sqrt()
    }
}

/// Every element of parameter `name`, row-major in its PyTorch shape.
pub fn weight_values(name: &str, shape: &[usize]) -> Vec<f64> {
    let n: usize = shape.iter().product();
    (0..n).map(|i| weight_value(name, shape, i)).collect()
}

/// max|got − want| / max|want|, the parity measure.
pub fn relative_error(got: &[f64], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len(), "lengths differ");
    let scale = want.iter().fold(0f64, |m, v| m.max(v.abs()));
    let diff = got
        .iter()
        .zip(want)
        .fold(0f64, |m, (g, w)| m.max((g - w).abs()));
    diff / scale
}

#[test]
fn the_weight_formula_reproduces_every_probe() {
    let probes = fixture().doc()["weights"]["probes"].as_array().unwrap();
    assert!(probes.len() >= 10, "{} probes", probes.len());
    for p in probes {
        let name = p["name"].as_str().unwrap();
        let shape: Vec<usize> = dims(&p["shape"]);
        let i = p["index"].as_u64().unwrap() as usize;
        assert_eq!(
            format!("{:016x}", fnv1a64(name)),
            p["fnv1a64"].as_str().unwrap(),
            "{name}"
        );
        let v = weight_value(name, &shape, i);
        // serde_json's default float parser is not correctly rounded (its `float_roundtrip`
        // feature is): the JSON text may come back 1 ulp off, so f64 is compared to 1 ulp and
        // the f32 value, which the f32 modules use, exactly.
        let want = p["value_f64"].as_f64().unwrap();
        assert!(
            v.to_bits().abs_diff(want.to_bits()) <= 1,
            "{name}[{i}]: {v:e} vs {want:e}"
        );
        assert_eq!(
            v as f32,
            p["value_f32"].as_f64().unwrap() as f32,
            "{name}[{i}]"
        );
    }
}

#[test]
fn every_case_parameter_count_is_the_sum_of_its_shapes() {
    let f = fixture();
    for case in ["encoder", "state_mlp", "unet", "vn"] {
        let total: usize = f
            .params(case)
            .iter()
            .map(|(_, s)| s.iter().product::<usize>())
            .sum();
        // The VN case counts its two modules apart (`equiv_extractor`, `rot_predictor`).
        let count = &f.case(case)["param_count"];
        let want = match count.as_object() {
            Some(parts) => parts.values().map(|v| v.as_u64().unwrap()).sum(),
            None => count.as_u64().unwrap(),
        };
        assert_eq!(total as u64, want, "{case}");
    }
    // The encoder's output array has the documented shape.
    assert_eq!(f.case_array("encoder", "outputs", "out").shape, vec![2, 16]);
}

#[test]
fn whole_tensors_and_the_error_measure() {
    // A whole tensor agrees with the probes of it; the measure is max|Δ| / max|ref|.
    let probes = fixture().doc()["weights"]["probes"].as_array().unwrap();
    let p = &probes[0];
    let name = p["name"].as_str().unwrap();
    let shape: Vec<usize> = dims(&p["shape"]);
    let all = weight_values(name, &shape);
    assert_eq!(all.len(), shape.iter().product::<usize>());
    let i = p["index"].as_u64().unwrap() as usize;
    assert_eq!(all[i], p["value_f64"].as_f64().unwrap());
    assert_eq!(relative_error(&[1.0, -2.5], &[1.0, -2.0]), 0.25);
    // Arrays read back with their values: the encoder's neighbours are indices in 0..48 and
    // each point's first neighbour is itself (stored nearest first).
    let nb = fixture().case_array("encoder", "inputs", "neighbors");
    assert_eq!(nb.shape, vec![2, 48, 10]);
    assert!(nb.values.iter().all(|&v| (0.0..48.0).contains(&v)));
    for (row, chunk) in nb.values.chunks(10).enumerate() {
        assert_eq!(chunk[0] as usize, row % 48);
    }
}
