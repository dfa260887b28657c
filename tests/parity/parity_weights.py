"""The closed-form parameter values of canopy's parity fixture (see tests/parity/README.md).

Every parameter of every module in the fixture is a pure function of (its full PyTorch
state_dict name, its shape, the flat row-major index i of the element), computed in f64 with
exact integer hashing and then rounded once to the module's dtype. A Rust implementation
recomputes each tensor from the same three things, so the fixture holds no weights.

    h      = FNV-1a 64 of the UTF-8 bytes of the name
             (h = 0xcbf29ce484222325; per byte: h ^= byte; h = h * 0x100000001b3 mod 2^64)
    x      = h + (i + 1) * 0x9E3779B97F4A7C15                           (mod 2^64)
    z      = splitmix64 finaliser of x:
             z = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9                   (mod 2^64)
             z = (z ^ (z >> 27)) * 0x94D049BB133111EB                   (mod 2^64)
             z =  z ^ (z >> 31)
    u      = (z >> 11) * 2^-53                                          (in [0, 1), exact in f64)
    s      = 2 u - 1                                                    (in [-1, 1), exact)

    value  = 1 + 0.25 s                 "scale": name ends in "affine_alpha", or a rank-1
                                        tensor whose name ends in ".weight" (LayerNorm /
                                        GroupNorm gamma)
           = 0.1 s                      "shift": name ends in "affine_beta" or ".bias"
           = s * sqrt(3 / fan_in)       "matrix": every other tensor (rank >= 2), with
                                        fan_in = numel / shape[0] (PyTorch's own fan-in rule,
                                        also for ConvTranspose1d's [in, out, k] weight)

Each operation is one IEEE-754 f64 operation (sqrt and / correctly rounded), so the Rust side
gets the same bits; the f64 value is then cast to f32 (round to nearest even) for f32 modules.
"""

import numpy as np

FNV_OFFSET = 0xCBF29CE484222325
FNV_PRIME = 0x100000001B3
GOLDEN = 0x9E3779B97F4A7C15
MIX1 = 0xBF58476D1CE4E5B9
MIX2 = 0x94D049BB133111EB
MASK = (1 << 64) - 1


def fnv1a64(name: str) -> int:
    h = FNV_OFFSET
    for b in name.encode("utf-8"):
        h ^= b
        h = (h * FNV_PRIME) & MASK
    return h


def unit_scalar(name: str, i: int) -> float:
    """s in [-1, 1) for element i of `name`: plain Python integers (the reference)."""
    x = (fnv1a64(name) + (i + 1) * GOLDEN) & MASK
    z = ((x ^ (x >> 30)) * MIX1) & MASK
    z = ((z ^ (z >> 27)) * MIX2) & MASK
    z ^= z >> 31
    u = float(z >> 11) * 2.0**-53
    return 2.0 * u - 1.0


def unit_array(name: str, n: int) -> np.ndarray:
    """s for elements 0..n of `name`, vectorised (uint64 arithmetic wraps mod 2^64)."""
    with np.errstate(over="ignore"):
        i = np.arange(1, n + 1, dtype=np.uint64)
        x = np.uint64(fnv1a64(name)) + i * np.uint64(GOLDEN)
        z = (x ^ (x >> np.uint64(30))) * np.uint64(MIX1)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(MIX2)
        z = z ^ (z >> np.uint64(31))
    u = (z >> np.uint64(11)).astype(np.float64) * 2.0**-53
    return 2.0 * u - 1.0


def kind_of(name: str, shape) -> str:
    if name.endswith("affine_alpha") or (len(shape) == 1 and name.endswith(".weight")):
        return "scale"
    if name.endswith("affine_beta") or name.endswith(".bias"):
        return "shift"
    if len(shape) < 2:
        raise ValueError(f"no rule for rank-{len(shape)} tensor {name}")
    return "matrix"


def values(name: str, shape) -> np.ndarray:
    """The f64 values of the tensor `name` with PyTorch shape `shape`, row-major."""
    shape = tuple(int(d) for d in shape)
    n = int(np.prod(shape)) if shape else 1
    s = unit_array(name, n)
    kind = kind_of(name, shape)
    if kind == "scale":
        v = 1.0 + 0.25 * s
    elif kind == "shift":
        v = 0.1 * s
    else:
        fan_in = n // shape[0]
        v = s * np.sqrt(3.0 / fan_in)
    return v.reshape(shape)


def fill(module, prefix: str):
    """Set every parameter of `module` (a torch.nn.Module) by the formula, names = prefix + the
    module's own state_dict name. Returns [(full name, shape)] in state_dict order. Refuses
    modules with buffers (none of the fixture's modules has one)."""
    import torch

    buffers = list(module.named_buffers())
    if buffers:
        raise ValueError(f"module has buffers, not covered by the formula: {buffers[0][0]}")
    out = []
    with torch.no_grad():
        for name, p in module.named_parameters():
            full = prefix + name
            v = values(full, p.shape)
            p.copy_(torch.from_numpy(v).to(p.dtype))
            out.append((full, list(p.shape)))
    return out


def self_test():
    """The vectorised path equals the integer reference (a few names, first/last elements)."""
    for name in ["model.final_conv.1.weight", "obs_encoder.xyz_extractor.local_grouper.affine_alpha", "x"]:
        arr = unit_array(name, 300)
        for i in (0, 1, 2, 150, 299):
            assert arr[i] == unit_scalar(name, i), (name, i)
