//! The allow-list of globals (`module.name` references) a pickle may contain.
//!
//! Nothing named here is ever imported or called: the reader decodes a few of them natively
//! (numpy arrays, dtypes and scalars, `OrderedDict`, torch storages and tensors) and records
//! the rest symbolically. The list still matters: it rejects, early and with a clear message,
//! any pickle that is not one of the expected kinds (such as one naming `os.system`).

/// numpy globals of array pickles (numpy 1.x and 2.x module names).
pub const NUMPY_GLOBALS: &[(&str, &str)] = &[
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
];

/// torch globals of legacy tensor pickles.
pub const TORCH_GLOBALS: &[(&str, &str)] = &[
    ("torch.storage", "_load_from_bytes"),
    ("torch._utils", "_rebuild_tensor"),
    ("torch._utils", "_rebuild_tensor_v2"),
    ("torch._utils", "_rebuild_parameter"),
    ("torch", "FloatStorage"),
    ("torch", "DoubleStorage"),
    ("torch", "HalfStorage"),
    ("torch", "BFloat16Storage"),
    ("torch", "LongStorage"),
    ("torch", "IntStorage"),
    ("torch", "ShortStorage"),
    ("torch", "CharStorage"),
    ("torch", "ByteStorage"),
    ("torch", "BoolStorage"),
];

/// The classes and functions an mjrl `GaussianMLP` pickle names besides numpy and torch
/// tensors; all are kept symbolic.
pub const MJRL_GLOBALS: &[(&str, &str)] = &[
    ("mjrl.policies.gaussian_mlp", "MLP"),
    ("mjrl.utils.fc_network", "FCNetwork"),
    ("torch.nn.modules.container", "ModuleList"),
    ("torch.nn.modules.linear", "Linear"),
    ("torch.nn.backends.thnn", "_get_thnn_function_backend"),
    ("torch._C", "_VariableFunctions"),
    ("builtins", "getattr"),
];

/// `collections.OrderedDict`, decoded as a dict.
pub const COLLECTIONS_GLOBALS: &[(&str, &str)] = &[("collections", "OrderedDict")];

fn owned(lists: &[&[(&str, &str)]]) -> Vec<(String, String)> {
    lists
        .iter()
        .flat_map(|l| l.iter())
        .map(|(m, n)| ((*m).to_string(), (*n).to_string()))
        .collect()
}

/// Everything above: what the hand_dapg demonstrations and policies need.
pub fn default_allow_list() -> Vec<(String, String)> {
    owned(&[
        NUMPY_GLOBALS,
        COLLECTIONS_GLOBALS,
        TORCH_GLOBALS,
        MJRL_GLOBALS,
    ])
}

/// Only numpy arrays and `OrderedDict`: enough for demonstration files.
pub fn numpy_allow_list() -> Vec<(String, String)> {
    owned(&[NUMPY_GLOBALS, COLLECTIONS_GLOBALS])
}
