//! Expert policy JSON: loading the published policies, round trips, and validation errors.

mod common;
use common::*;
use serde_json::Value;
use soil_nn::{GaussianPolicy, PolicyError};

const TASKS: [(&str, [usize; 4]); 4] = [
    ("relocate-v0", [39, 32, 32, 30]),
    ("pen-v0", [45, 64, 64, 24]),
    ("door-v0", [39, 32, 32, 28]),
    ("hammer-v0", [46, 32, 32, 26]),
];

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// The README formula, evaluated directly from the JSON values:
/// x = (obs − in_shift)/(in_scale + 1e-8); x = tanh(W x + b) for all but the last layer;
/// mean = (W_last x + b_last) * out_scale + out_shift.
fn reference_mean(j: &Value, obs: &[f64]) -> Vec<f64> {
    let (shift, scale) = (f64s(&j["in_shift"]), f64s(&j["in_scale"]));
    let mut x: Vec<f64> = obs
        .iter()
        .zip(&shift)
        .zip(&scale)
        .map(|((o, s), c)| (o - s) / (c + 1e-8))
        .collect();
    let layers = j["layers"].as_array().unwrap();
    for (l, layer) in layers.iter().enumerate() {
        let b = f64s(&layer["bias"]);
        let w: Vec<Vec<f64>> = layer["weight"]
            .as_array()
            .unwrap()
            .iter()
            .map(f64s)
            .collect();
        let mut z: Vec<f64> = w
            .iter()
            .zip(&b)
            .map(|(row, b)| row.iter().zip(&x).map(|(a, c)| a * c).sum::<f64>() + b)
            .collect();
        if l + 1 < layers.len() {
            z.iter_mut().for_each(|v| *v = v.tanh());
        }
        x = z;
    }
    let (oshift, oscale) = (f64s(&j["out_shift"]), f64s(&j["out_scale"]));
    x.iter()
        .zip(&oscale)
        .zip(&oshift)
        .map(|((z, s), t)| z * s + t)
        .collect()
}

#[test]
fn expert_policies_load_and_match_the_reference_formula() {
    let Some(dir) = data_dir() else { return };
    for (task, sizes) in TASKS {
        let path = dir.join("policies").join(format!("{task}.json"));
        let text = std::fs::read_to_string(&path).unwrap();
        let p = GaussianPolicy::from_json_str(&text).unwrap_or_else(|e| panic!("{task}: {e}"));
        let j: Value = serde_json::from_str(&text).unwrap();
        assert_eq!(p.layer_sizes(), &sizes, "{task}");
        assert_eq!(p.task(), task);
        assert_eq!(p.min_log_std(), -3.0);
        p.check_dims(sizes[0], sizes[3]).unwrap();
        assert_eq!(
            p.log_std(),
            &f64s(&j["log_std"])[..],
            "{task}: log_std unchanged (all ≥ −3)"
        );
        // parameters equal the JSON numbers bit for bit, in the spec's flattening order
        let mut flat = Vec::new();
        for layer in j["layers"].as_array().unwrap() {
            for row in layer["weight"].as_array().unwrap() {
                flat.extend(f64s(row));
            }
            flat.extend(f64s(&layer["bias"]));
        }
        flat.extend(f64s(&j["log_std"]));
        assert_eq!(p.params(), &flat[..], "{task}");

        // fixed observations around the data distribution: in_shift + in_scale ⊙ pattern
        let (shift, scale) = (f64s(&j["in_shift"]), f64s(&j["in_scale"]));
        let n = sizes[0];
        let m = sizes[3];
        let mut batch = Vec::new();
        for k in 0..3 {
            let obs: Vec<f64> = (0..n)
                .map(|i| shift[i] + scale[i] * ((i * 7 + k * 3) as f64 * 0.37).sin())
                .collect();
            let want = reference_mean(&j, &obs);
            let mut got = vec![0.0; m];
            p.mean(&obs, &mut got);
            for (g, w) in got.iter().zip(&want) {
                assert!(
                    (g - w).abs() <= 1e-12 * (1.0 + w.abs()),
                    "{task}: mean {g} vs reference {w}"
                );
            }
            batch.extend(obs);
        }
        let mut mu = vec![0.0; 3 * m];
        p.means(&batch, &mut mu);
        for k in 0..3 {
            let want = reference_mean(&j, &batch[k * n..(k + 1) * n]);
            for (g, w) in mu[k * m..(k + 1) * m].iter().zip(&want) {
                assert!(
                    (g - w).abs() <= 1e-12 * (1.0 + w.abs()),
                    "{task}: batched mean {g} vs reference {w}"
                );
            }
        }
    }
}

#[test]
fn expert_json_round_trips_exactly() {
    let Some(dir) = data_dir() else { return };
    for (task, _) in TASKS {
        let text =
            std::fs::read_to_string(dir.join("policies").join(format!("{task}.json"))).unwrap();
        let p = GaussianPolicy::from_json_str(&text).unwrap();
        let written = p.to_json_string();
        let q = GaussianPolicy::from_json_str(&written).unwrap();
        assert_eq!(p.params(), q.params(), "{task}");
        assert_eq!(p.in_shift(), q.in_shift());
        assert_eq!(p.in_scale(), q.in_scale());
        assert_eq!(p.out_shift(), q.out_shift());
        assert_eq!(p.out_scale(), q.out_scale());
        assert_eq!(p.task(), q.task());
        assert_eq!(p.to_json(), q.to_json());
        // same keys as the input file
        let a: Value = serde_json::from_str(&text).unwrap();
        let b: Value = serde_json::from_str(&written).unwrap();
        let keys = |v: &Value| v.as_object().unwrap().keys().cloned().collect::<Vec<_>>();
        let (mut ka, mut kb) = (keys(&a), keys(&b));
        ka.sort();
        kb.sort();
        assert_eq!(ka, kb);
    }
}

#[test]
fn check_dims_names_both_sizes() {
    let p = GaussianPolicy::new(39, 28, &[32, 32], 0.0, &mut rng(1));
    assert!(p.check_dims(39, 28).is_ok());
    let e = p.check_dims(45, 28).unwrap_err().to_string();
    assert_eq!(
        e,
        "policy expects 39-dim observations but the task gives 45"
    );
    let e = p.check_dims(39, 30).unwrap_err().to_string();
    assert!(e.contains("28") && e.contains("30"), "{e}");
}

/// A synthetic 39-32-32-28 policy as a JSON value (no data files needed).
fn synthetic() -> Value {
    let mut r = rng(7);
    let mut p = GaussianPolicy::new(39, 28, &[32, 32], -0.5, &mut r);
    p.set_task("door-v0");
    serde_json::from_str(&p.to_json_string()).unwrap()
}

fn err_of(v: &Value) -> String {
    match GaussianPolicy::from_json_str(&v.to_string()) {
        Ok(_) => panic!("accepted an invalid policy"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn synthetic_round_trip_and_serde_impls() {
    let v = synthetic();
    let p = GaussianPolicy::from_json_str(&v.to_string()).unwrap();
    let q: GaussianPolicy = serde_json::from_value(serde_json::to_value(&p).unwrap()).unwrap();
    assert_eq!(p.params(), q.params());
    // a policy with min_log_std written as an integer (as the expert files do) reads fine
    let mut w = v.clone();
    w["min_log_std"] = Value::from(-3);
    assert_eq!(
        GaussianPolicy::from_json_str(&w.to_string())
            .unwrap()
            .min_log_std(),
        -3.0
    );
}

#[test]
fn wrong_weight_shape_is_rejected_naming_both_sizes() {
    let mut v = synthetic();
    for row in v["layers"][1]["weight"].as_array_mut().unwrap() {
        row.as_array_mut().unwrap().pop();
    }
    assert_eq!(
        err_of(&v),
        "layer 2 weight is 32×31 but layer_sizes says 32×32"
    );

    let mut v = synthetic();
    v["layers"][0]["weight"].as_array_mut().unwrap().pop();
    assert_eq!(
        err_of(&v),
        "layer 1 weight is 31×39 but layer_sizes says 32×39"
    );

    let mut v = synthetic();
    v["layers"][2]["weight"][5].as_array_mut().unwrap().pop();
    let e = err_of(&v);
    assert!(
        e.contains("layer 3 weight row 5 has 31 entries") && e.contains("32"),
        "{e}"
    );

    let mut v = synthetic();
    v["layers"][2]["bias"]
        .as_array_mut()
        .unwrap()
        .push(Value::from(0.5));
    assert_eq!(
        err_of(&v),
        "layer 3 bias has 29 entries but layer_sizes says 28"
    );

    let mut v = synthetic();
    v["log_std"].as_array_mut().unwrap().pop();
    assert_eq!(
        err_of(&v),
        "log_std has 27 entries but the policy has 28 action dims"
    );

    let mut v = synthetic();
    v["in_scale"].as_array_mut().unwrap().pop();
    assert_eq!(
        err_of(&v),
        "in_scale has 38 entries but the policy has 39 observation dims"
    );

    let mut v = synthetic();
    v["obs_dim"] = Value::from(45);
    let e = err_of(&v);
    assert!(e.contains("obs_dim is 45") && e.contains("39"), "{e}");

    let mut v = synthetic();
    v["layer_sizes"] = serde_json::json!([39, 32, 28]);
    let e = err_of(&v);
    assert!(e.contains("3 layers") && e.contains("2"), "{e}");
}

#[test]
fn non_finite_numbers_are_rejected_naming_the_field() {
    for (token, path) in [
        ("NaN", "w"),
        ("Infinity", "log_std"),
        ("-Infinity", "in_shift"),
        ("null", "out_scale"),
    ] {
        let mut v = synthetic();
        let slot = match path {
            "w" => &mut v["layers"][1]["weight"][3][7],
            "log_std" => &mut v["log_std"][4],
            "in_shift" => &mut v["in_shift"][0],
            _ => &mut v["out_scale"][27],
        };
        *slot = Value::from("__MARK__");
        let text = v.to_string().replace("\"__MARK__\"", token);
        let e = GaussianPolicy::from_json_str(&text)
            .unwrap_err()
            .to_string();
        let field = match path {
            "w" => "layers[1].weight[3][7]",
            "log_std" => "log_std[4]",
            "in_shift" => "in_shift[0]",
            _ => "out_scale[27]",
        };
        assert!(
            e.contains(field) && e.contains("not finite"),
            "{token}: {e}"
        );
    }
    // a NaN string inside a string value is not a number token and stays a syntax/type error
    let mut v = synthetic();
    v["task"] = Value::from("NaN Infinity");
    assert!(GaussianPolicy::from_json_str(&v.to_string()).is_ok());
    let mut v = synthetic();
    v["min_log_std"] = Value::from("__MARK__");
    let e = GaussianPolicy::from_json_str(&v.to_string().replace("\"__MARK__\"", "NaN"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("min_log_std"), "{e}");
}

#[test]
fn unknown_nonlinearity_and_bad_syntax_are_rejected() {
    let mut v = synthetic();
    v["nonlinearity"] = Value::from("sigmoid");
    let e = err_of(&v);
    assert!(e.contains("sigmoid"), "{e}");
    let mut v = synthetic();
    v["nonlinearity"] = Value::from("relu");
    assert!(GaussianPolicy::from_json_str(&v.to_string()).is_ok());
    assert!(matches!(
        GaussianPolicy::from_json_str("{\"task\": 1"),
        Err(PolicyError::Json(_))
    ));
}

#[test]
fn from_parts_builds_the_same_policy_and_validates() {
    let v = synthetic();
    let p = GaussianPolicy::from_json_str(&v.to_string()).unwrap();
    let sizes = p.layer_sizes().to_vec();
    let layers: Vec<(Vec<f64>, Vec<f64>)> = (0..3)
        .map(|l| {
            let lv = p.layout().layer(p.net_params(), l);
            (lv.weight.to_vec(), lv.bias.to_vec())
        })
        .collect();
    let parts = |layers: Vec<(Vec<f64>, Vec<f64>)>| {
        GaussianPolicy::from_parts(
            &sizes,
            layers,
            p.log_std().to_vec(),
            -3.0,
            p.in_shift().to_vec(),
            p.in_scale().to_vec(),
            p.out_shift().to_vec(),
            p.out_scale().to_vec(),
        )
    };
    let q = parts(layers.clone()).unwrap();
    assert_eq!(q.params(), p.params());
    let mut bad = layers.clone();
    bad[1].0.pop();
    assert_eq!(
        parts(bad).unwrap_err().to_string(),
        "layer 2 weight has 1023 entries but layer_sizes says 32×32 = 1024"
    );
    let mut bad = layers.clone();
    bad[0].0[40] = f64::NAN;
    let e = parts(bad).unwrap_err().to_string();
    assert!(e.contains("layers[0].weight[1][1]"), "{e}");
    let mut bad = layers;
    bad.pop();
    assert!(parts(bad).unwrap_err().to_string().contains("2 layers"));
}
