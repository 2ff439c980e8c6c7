//! The checker on a hand-written `cargo metadata` fixture with exactly one
//! forbidden edge (engine -> util -> mio), variations of it, and the
//! workspace's own rules on the workspace's own metadata.

use std::path::Path;
use std::process::Command;

use lightstage_deps_check::{Graph, Rules, Violation, check};
use serde_json::{Value, json};

const FIXTURE: &str = include_str!("fixtures/metadata-one-forbidden-edge.json");
const RULES: &str = include_str!("fixtures/rules.toml");

fn violations(metadata: &str) -> Vec<Violation> {
    let graph = Graph::from_metadata(metadata).unwrap();
    check(&graph, &Rules::parse(RULES).unwrap())
}

/// The fixture with `edit` applied to the resolve node of `id`'s deps.
fn edited(id: &str, edit: impl FnOnce(&mut Vec<Value>)) -> String {
    let mut metadata: Value = serde_json::from_str(FIXTURE).unwrap();
    let nodes = metadata["resolve"]["nodes"].as_array_mut().unwrap();
    let node = nodes.iter_mut().find(|n| n["id"] == id).unwrap();
    edit(node["deps"].as_array_mut().unwrap());
    metadata.to_string()
}

const ENGINE: &str = "path+file:///ws/engine#0.1.0";
const UTIL: &str = "path+file:///ws/util#0.1.0";
const WEB: &str = "path+file:///ws/web#0.1.0";

#[test]
fn the_one_forbidden_edge_is_named_with_its_chain() {
    let found = violations(FIXTURE);
    assert_eq!(
        found,
        vec![Violation::Forbidden {
            krate: "engine".into(),
            target: "mio".into(),
            path: vec!["engine".into(), "util".into(), "mio".into()],
        }]
    );
    assert_eq!(
        found[0].to_string(),
        "engine -> util -> mio: engine must never depend on mio"
    );
}

#[test]
fn without_that_edge_nothing_is_reported() {
    let metadata = edited(UTIL, Vec::clear);
    assert_eq!(violations(&metadata), vec![]);
}

#[test]
fn a_dev_dependency_is_not_followed_but_the_same_edge_as_normal_is() {
    // engine's dev-dependency on tokio is in the fixture and not reported;
    // made a normal dependency it is.
    let metadata = edited(ENGINE, |deps| {
        for dep in deps.iter_mut().filter(|d| d["name"] == "tokio") {
            dep["dep_kinds"] = json!([{"kind": null, "target": null}]);
        }
    });
    let found = violations(&metadata);
    assert!(found.contains(&Violation::Forbidden {
        krate: "engine".into(),
        target: "tokio".into(),
        path: vec!["engine".into(), "tokio".into()],
    }));
    // mio is now reachable two ways, each three names long: named once.
    let mio: Vec<_> = found
        .iter()
        .filter_map(|v| match v {
            Violation::Forbidden { target, path, .. } if target == "mio" => Some(path.len()),
            _ => None,
        })
        .collect();
    assert_eq!(mio, vec![3], "{found:?}");
}

#[test]
fn a_direct_dependency_outside_may_is_named() {
    let metadata = edited(UTIL, |deps| {
        deps.clear();
        deps.push(
            json!({"name": "web", "pkg": WEB, "dep_kinds": [{"kind": null, "target": null}]}),
        );
    });
    let found = violations(&metadata);
    assert!(found.contains(&Violation::NotAllowed {
        krate: "util".into(),
        dep: "web".into()
    }));
    // util now reaches tokio through web.
    assert!(found.contains(&Violation::Forbidden {
        krate: "util".into(),
        target: "tokio".into(),
        path: vec!["util".into(), "web".into(), "tokio".into()],
    }));
}

#[test]
fn a_rule_for_a_crate_that_is_not_a_member_is_reported() {
    let rules = Rules::parse("[crate.ghost]\nnever = [\"tokio\"]\n").unwrap();
    let graph = Graph::from_metadata(FIXTURE).unwrap();
    assert_eq!(
        check(&graph, &rules),
        vec![Violation::UnknownCrate {
            krate: "ghost".into()
        }]
    );
}

#[test]
fn a_misspelt_rule_key_is_refused() {
    let err = Rules::parse("[crate.engine]\nnevr = [\"tokio\"]\n").unwrap_err();
    assert!(err.to_string().contains("nevr"), "{err}");
}

#[test]
fn metadata_without_a_resolve_graph_is_refused() {
    let err = Graph::from_metadata(r#"{"packages": [], "workspace_members": [], "resolve": null}"#)
        .unwrap_err();
    assert!(err.to_string().contains("--no-deps"), "{err}");
}

fn run_binary(args: &[&str]) -> std::process::Output {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    Command::new(env!("CARGO_BIN_EXE_deps-check"))
        .args(args)
        .current_dir(root)
        .output()
        .unwrap()
}

#[test]
fn the_binary_fails_naming_the_forbidden_edge() {
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let out = run_binary(&[
        "--rules",
        fixtures.join("rules.toml").to_str().unwrap(),
        "--metadata",
        fixtures
            .join("metadata-one-forbidden-edge.json")
            .to_str()
            .unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert_eq!(
        stderr.trim(),
        "deps-check: engine -> util -> mio: engine must never depend on mio"
    );
}

#[test]
fn the_workspace_follows_its_own_rules() {
    let out = run_binary(&[]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("follow .ci/layering.toml"));
}
