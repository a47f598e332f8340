//! hand_dapg files: the real door demonstrations and the four policies (against their JSON
//! conversions), a small numpy-written demo file, and validation errors.

mod common;

use common::fixtures::MINI_DEMOS;
use common::W;
use soil_pickle::hand_dapg::{demos_from_value, policy_from_value};
use soil_pickle::{loads, read_demos, read_policy, HandDapgError, PickleError, ScalarKind, Value};

const DOOR_T: [usize; 25] = [
    300, 300, 300, 300, 300, 293, 284, 265, 265, 291, 247, 236, 271, 242, 277, 257, 260, 223, 257,
    277, 288, 289, 256, 226, 225,
];

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1.0)
}

#[test]
fn door_demonstrations() {
    let Some(bytes) = common::read(common::DOOR_DEMOS) else {
        return;
    };
    let t = std::time::Instant::now();
    let eps = read_demos(&bytes).unwrap();
    println!("read {} bytes in {:?}", bytes.len(), t.elapsed());
    assert_eq!(eps.len(), 25);
    let lens: Vec<usize> = eps.iter().map(|e| e.observations.rows).collect();
    assert_eq!(lens, DOOR_T);
    assert_eq!(lens.iter().sum::<usize>(), 6729);
    for e in &eps {
        assert_eq!(e.observations.cols, 39);
        let a = e.actions.as_ref().unwrap();
        assert_eq!((a.rows, a.cols), (e.observations.rows, 28));
        assert_eq!(e.rewards.len(), e.observations.rows);
        let keys: Vec<&str> = e.init_state.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(keys, ["door_body_pos", "qpos", "qvel"]);
        let lens: Vec<usize> = e.init_state.iter().map(|(_, v)| v.len()).collect();
        assert_eq!(lens, [3, 30, 30]);
    }
    // Reference values computed with numpy from the same file.
    let rewards: f64 = eps.iter().flat_map(|e| &e.rewards).sum();
    assert!(close(rewards, 19852.51631336382, 1e-12), "{rewards}");
    let obs: f64 = eps.iter().flat_map(|e| &e.observations.data).sum();
    assert!(close(obs, 53513.33615538705, 1e-12), "{obs}");
    let act: f64 = eps
        .iter()
        .flat_map(|e| &e.actions.as_ref().unwrap().data)
        .sum();
    assert!(close(act, -18649.262473835788, 1e-12), "{act}");
    let init: f64 = eps
        .iter()
        .flat_map(|e| e.init_state.iter().flat_map(|(_, v)| v))
        .sum();
    assert!(close(init, 10.876373, 1e-9), "{init}");
    assert_eq!(
        &eps[0].observations.row(0)[..4],
        &[
            -0.013072555884718891,
            -0.07520938664674759,
            0.39234668016433716,
            0.1427980661392212
        ]
    );
    assert_eq!(
        &eps[24].actions.as_ref().unwrap().row(224)[25..],
        &[0.5769168528226706, -0.6439117858043083, 0.2796040734692336]
    );
    assert_eq!(
        &eps[3].rewards[..2],
        &[-0.283464870101813, -0.2849661000338861]
    );
    assert_eq!(
        eps[0].init_state[0].1,
        vec![-0.14956800000000006, 0.243598, 0.381253]
    );
    // Generous: the test profile is optimized; the release figure is far lower.
    assert!(t.elapsed().as_secs_f64() < 2.0);
}

#[test]
fn demos_reader_accepts_only_numpy_globals() {
    let Some(bytes) = common::read(&common::policy_path("door")) else {
        return;
    };
    let e = read_demos(&bytes).unwrap_err();
    assert!(
        matches!(&e, HandDapgError::Pickle(PickleError::GlobalNotAllowed { module, .. }) if module == "mjrl.policies.gaussian_mlp"),
        "{e}"
    );
}

fn json_vec(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn policies_equal_their_json() {
    let sizes = [
        ("relocate", [39, 32, 32, 30]),
        ("pen", [45, 64, 64, 24]),
        ("door", [39, 32, 32, 28]),
        ("hammer", [46, 32, 32, 26]),
    ];
    for (task, want_sizes) in sizes {
        let Some(bytes) = common::read(&common::policy_path(task)) else {
            return;
        };
        let Some(json) = common::read(&format!("policies/{task}-v0.json")) else {
            return;
        };
        let j: serde_json::Value = serde_json::from_slice(&json).unwrap();
        let p = read_policy(&bytes).unwrap_or_else(|e| panic!("{task}: {e}"));
        assert_eq!(p.layer_sizes(), want_sizes, "{task}");
        assert_eq!(j["layer_sizes"].as_array().unwrap().len(), 4);
        let jl = j["layers"].as_array().unwrap();
        assert_eq!(jl.len(), p.layers.len());
        for (l, jl) in p.layers.iter().zip(jl) {
            let w: Vec<f64> = jl["weight"]
                .as_array()
                .unwrap()
                .iter()
                .flat_map(json_vec)
                .collect();
            assert_eq!(l.weight, w, "{task} weight");
            assert_eq!(l.bias, json_vec(&jl["bias"]), "{task} bias");
            // float32 storage, widened exactly.
            assert!(l.weight.iter().all(|&x| f64::from(x as f32) == x));
        }
        assert_eq!(p.log_std, json_vec(&j["log_std"]), "{task}");
        assert_eq!(p.min_log_std, j["min_log_std"].as_f64().unwrap());
        for (name, got) in [
            ("in_shift", &p.in_shift),
            ("in_scale", &p.in_scale),
            ("out_shift", &p.out_shift),
            ("out_scale", &p.out_scale),
        ] {
            assert_eq!(got, &json_vec(&j[name]), "{task} {name}");
        }
        assert_eq!(p.obs_dim() as u64, j["obs_dim"].as_u64().unwrap());
        assert_eq!(p.act_dim() as u64, j["act_dim"].as_u64().unwrap());
        assert_eq!(j["nonlinearity"], "tanh");
    }
}

#[test]
fn policy_pickle_layout() {
    // Documents what the pickles hold: float32 tensors; normalization both as float32 tensors
    // (used) and as float64 numpy arrays in `transformations` (None for pen); an old_model.
    let Some(bytes) = common::read(&common::policy_path("door")) else {
        return;
    };
    let v = loads(&bytes).unwrap();
    let model = v.attr("model").unwrap();
    let t = model.attr("in_shift").unwrap().as_tensor().unwrap();
    assert_eq!(t.dtype.kind, ScalarKind::F32);
    let a = model
        .attr("transformations")
        .unwrap()
        .get("in_shift")
        .unwrap()
        .as_array()
        .unwrap();
    assert_eq!(a.dtype.kind, ScalarKind::F64);
    assert!(a
        .data
        .iter()
        .zip(&t.data)
        .all(|(x, y)| (x - y).abs() < 1e-6));
    assert!(v.attr("old_model").is_some() && v.attr("old_log_std").is_some());
    let w = v.attr("trainable_params").unwrap().as_seq().unwrap()[0]
        .as_tensor()
        .unwrap();
    assert!(w.is_parameter && w.shape == [32, 39]);
    assert!(matches!(v.attr("d"), Some(Value::Int(_))));

    let Some(bytes) = common::read(&common::policy_path("pen")) else {
        return;
    };
    let v = loads(&bytes).unwrap();
    assert_eq!(
        v.attr("model")
            .unwrap()
            .attr("transformations")
            .unwrap()
            .get("in_shift"),
        Some(&Value::None)
    );
}

/// Replace the value at a path of attribute / key names in a policy tree.
fn edit(v: &mut Value, path: &[&str], f: &mut dyn FnMut(&mut Value)) {
    let Some((first, rest)) = path.split_first() else {
        return f(v);
    };
    let dict = match v {
        Value::Object { state: Some(s), .. } => &mut **s,
        d => d,
    };
    let Value::Dict(pairs) = dict else {
        panic!("not a dict at {first}")
    };
    let (_, child) = pairs
        .iter_mut()
        .rev()
        .find(|(k, _)| k.as_str() == Some(first))
        .unwrap_or_else(|| panic!("no {first}"));
    edit(child, rest, f);
}

#[test]
fn policy_validation_errors() {
    let Some(bytes) = common::read(&common::policy_path("door")) else {
        return;
    };
    let base = loads(&bytes).unwrap();
    let check = |path: &[&str], f: &mut dyn FnMut(&mut Value), want: &str| {
        let mut v = base.clone();
        edit(&mut v, path, f);
        let e = policy_from_value(&v).unwrap_err().to_string();
        assert!(e.contains(want), "{path:?}: {e}");
    };
    let layer1 = [
        "model",
        "_modules",
        "fc_layers",
        "_modules",
        "1",
        "_parameters",
    ];
    check(
        &[&layer1[..], &["weight"]].concat(),
        &mut |v| {
            if let Value::Tensor(t) = v {
                t.data[40] = f64::NAN;
            }
        },
        "policy.model.fc_layers[1].weight: non-finite value NaN at row 1, column 8",
    );
    check(
        &[&layer1[..], &["bias"]].concat(),
        &mut |v| {
            if let Value::Tensor(t) = v {
                t.data.pop();
                t.shape = vec![31];
            }
        },
        "policy.model.fc_layers[1].bias: shape [31], the weight has 32 outputs",
    );
    check(
        &[&layer1[..], &["weight"]].concat(),
        &mut |v| {
            if let Value::Tensor(t) = v {
                t.shape = vec![32, 16];
                t.data.truncate(512);
            }
        },
        "policy.model.fc_layers[1]: in_features is 32, the weight says 16",
    );
    check(
        &["log_std"],
        &mut |v| *v = Value::Str("x".into()),
        "policy.log_std: expected a tensor or array, got str",
    );
    check(
        &["model", "in_shift"],
        &mut |v| {
            if let Value::Tensor(t) = v {
                t.data.push(0.0);
            }
        },
        "policy.model.in_shift has 40 values, expected 39",
    );
    check(
        &["model", "nonlinearity"],
        &mut |v| {
            if let Value::Reduce { args, .. } = v {
                **args = Value::Tuple(vec![Value::None, Value::Str("relu".into())]);
            }
        },
        "nonlinearity is 'relu'",
    );
    check(
        &["n"],
        &mut |v| *v = Value::Int(40),
        "policy.n is 40, the layers say 39",
    );
    check(
        &["model", "_modules", "fc_layers", "_modules"],
        &mut |v| {
            if let Value::Dict(d) = v {
                d.swap(0, 1);
            }
        },
        "module key '1', expected '0'",
    );
    let e = policy_from_value(&Value::List(vec![]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("expected an mjrl GaussianMLP"), "{e}");
}

#[test]
fn numpy_written_mini_demos() {
    let eps = read_demos(MINI_DEMOS).unwrap();
    assert_eq!(eps.len(), 2);
    assert_eq!((eps[0].observations.rows, eps[0].observations.cols), (3, 4));
    assert_eq!(
        eps[1].observations.data[..2],
        [1.3664634705496859, -0.6651946734866135]
    );
    assert_eq!(
        eps[0].actions.as_ref().unwrap().data[5],
        0.08292244049818343
    );
    assert_eq!(eps[1].rewards, vec![0.5408455846858077, 0.2146591225063409]);
    assert_eq!(
        eps[0].init_state[0],
        ("qpos".to_string(), vec![0.0, 1.0, 2.0])
    );
    assert_eq!(
        eps[0].init_state[2],
        ("door_body_pos".to_string(), vec![0.1, 0.2, 0.3])
    );
}

/// A demos pickle of episodes described by (T, obs cols, act cols, optional NaN position).
fn demo_pickle(
    eps: &[(usize, usize, usize)],
    edit: impl Fn(usize, &str, &mut Vec<f64>),
) -> Vec<u8> {
    let mut w = W::proto(3);
    w.empty_list().mark();
    for (i, &(t, oc, ac)) in eps.iter().enumerate() {
        w.empty_dict().mark();
        for (key, rows, cols) in [
            ("observations", t, oc),
            ("actions", t, ac),
            ("rewards", t, 0),
        ] {
            let n = if cols == 0 { rows } else { rows * cols };
            let mut data: Vec<f64> = (0..n).map(|x| x as f64 * 0.5).collect();
            edit(i, key, &mut data);
            let shape: Vec<usize> = if cols == 0 {
                vec![rows]
            } else {
                vec![rows, cols]
            };
            w.str_(key).np_f64(&shape, &data);
        }
        w.str_("init_state_dict")
            .empty_dict()
            .mark()
            .str_("qpos")
            .np_f64(&[2], &[1.0, 2.0])
            .setitems();
        w.setitems();
    }
    w.appends().stop().finish()
}

#[test]
fn demo_validation_errors() {
    let ok = demo_pickle(&[(3, 4, 2), (2, 4, 2)], |_, _, _| {});
    let eps = read_demos(&ok).unwrap();
    assert_eq!(eps[1].rewards, vec![0.0, 0.5]);

    let nan = demo_pickle(&[(3, 4, 2), (2, 4, 2)], |i, k, d| {
        if i == 1 && k == "actions" {
            d[3] = f64::INFINITY;
        }
    });
    let e = read_demos(&nan).unwrap_err();
    assert_eq!(
        e.to_string(),
        "episode 1 'actions': non-finite value inf at row 1, column 1"
    );
    let nan = demo_pickle(&[(3, 4, 2)], |_, k, d| {
        if k == "rewards" {
            d[2] = f64::NAN;
        }
    });
    assert_eq!(
        read_demos(&nan).unwrap_err().to_string(),
        "episode 0 'rewards': non-finite value NaN at index 2"
    );

    let e = read_demos(&demo_pickle(&[(3, 4, 2), (2, 5, 2)], |_, _, _| {}))
        .unwrap_err()
        .to_string();
    assert_eq!(e, "episode 1: observations have 5 columns, episode 0 has 4");
    let e = read_demos(&demo_pickle(&[(0, 4, 2)], |_, _, _| {}))
        .unwrap_err()
        .to_string();
    assert_eq!(e, "episode 0: 'observations' has no rows");

    // Rows that disagree, missing keys, wrong dimensionality, wrong top level.
    let mut w = W::proto(3);
    w.empty_list().mark().empty_dict().mark();
    w.str_("observations").np_f64(&[2, 1], &[0.0, 1.0]);
    w.str_("actions").np_f64(&[3, 1], &[0.0; 3]);
    w.str_("rewards").np_f64(&[2], &[0.0; 2]);
    w.str_("init_state_dict").empty_dict();
    w.setitems().appends().stop();
    assert_eq!(
        read_demos(&w.finish()).unwrap_err().to_string(),
        "episode 0: 3 actions but 2 observations"
    );

    let mut w = W::proto(3);
    w.empty_list()
        .mark()
        .empty_dict()
        .empty_dict()
        .mark()
        .str_("observations")
        .np_f64(&[2, 1], &[0.0, 1.0])
        .setitems()
        .appends()
        .stop();
    assert_eq!(
        read_demos(&w.finish()).unwrap_err().to_string(),
        "missing key 'observations' in episode 0"
    );

    let mut w = W::proto(3);
    w.empty_list()
        .mark()
        .empty_dict()
        .mark()
        .str_("observations")
        .np_f64(&[2], &[0.0, 1.0])
        .setitems()
        .appends()
        .stop();
    assert_eq!(
        read_demos(&w.finish()).unwrap_err().to_string(),
        "episode 0 'observations': expected a 2-D array, got shape [2]"
    );

    let e = demos_from_value(Value::Dict(vec![]))
        .unwrap_err()
        .to_string();
    assert_eq!(
        e,
        "expected a list of episode dicts at the top level, got dict"
    );
}
