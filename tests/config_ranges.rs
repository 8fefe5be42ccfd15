//! No setting can crash goalrl: every numeric key of the resolved configs, set to NaN, −1, 0 and
//! 1e30 through `--set`, is either refused naming the key or trains briefly — never a panic.

#[allow(dead_code)] // this file uses only the tiny settings and the binary
mod common;
use common::{TINY, goalrl};

/// The dotted keys of every numeric value in `goalrl check-config FILE`'s resolved TOML.
fn numeric_keys(config: &str) -> Vec<String> {
    let out = goalrl().args(["check-config", config]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let doc: toml::Table = toml::from_str(&String::from_utf8_lossy(&out.stdout)).unwrap();
    let mut keys = Vec::new();
    for (section, v) in &doc {
        for (k, v) in v.as_table().into_iter().flatten() {
            if v.is_integer() || v.is_float() {
                keys.push(format!("{section}.{k}"));
            }
        }
    }
    assert!(keys.len() > 30, "{keys:?}");
    keys
}

#[test]
fn every_numeric_setting_is_checked_or_harmless() {
    let tmp = tempfile::tempdir().unwrap();
    let mut ran = Vec::new();
    for config in ["configs/pointmass_gather_gated.toml", "configs/pointmass_gather_hard_attention.toml"] {
        for key in numeric_keys(config) {
            for value in ["nan", "-1", "0", "1e30"] {
                let set = format!("{key}={value}");
                let check = goalrl().args(["check-config", config, "--set", &set]).output().unwrap();
                let err = String::from_utf8_lossy(&check.stderr);
                assert!(!err.contains("panicked"), "{set}: check-config panicked: {err}");
                if !check.status.success() {
                    assert!(err.contains(&key), "{set} was refused without naming {key}: {err}");
                    continue;
                }
                // Accepted: it must train (a few fragments, serially, with a time backstop).
                let dir = tmp.path().join(format!("run-{}", ran.len()));
                let out = goalrl()
                    .args([
                        "train",
                        "--config",
                        config,
                        "--serial",
                        "--max-env-steps",
                        "400",
                        "--max-minutes",
                        "0.5",
                    ])
                    .args(TINY)
                    .args([
                        "--set",
                        "run.setter_batch_fragments=2",
                        "--set",
                        "reacher.hidden=8",
                        "--set",
                        &set,
                    ])
                    .arg("--run-dir")
                    .arg(&dir)
                    .output()
                    .unwrap();
                let err = String::from_utf8_lossy(&out.stderr);
                assert!(out.status.success(), "{set} was accepted but training failed: {err}");
                ran.push(set);
            }
        }
    }
    eprintln!("accepted and trained: {ran:?}");
}
