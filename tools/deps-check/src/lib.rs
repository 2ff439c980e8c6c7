//! The workspace's dependency rules, checked against the resolved graph
//! that `cargo metadata` prints.
//!
//! A rule names a crate of the workspace and says two things:
//! - `may`: the crates of the workspace it may depend on directly (a direct
//!   dependency on any other member is a violation);
//! - `never`: packages it must never reach, directly or through any chain
//!   of normal or build dependencies (a dev-dependency is not followed:
//!   tests may use what the library must not).
//!
//! A violation names the crate, the rule and the shortest chain that breaks
//! it, e.g. `lightstage-capture -> lightstage-drivers -> tokio`.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::fmt;

use serde::Deserialize;

/// Why the rules or the metadata could not be read.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("rules: {0}")]
    Rules(#[from] toml::de::Error),
    #[error("cargo metadata: {0}")]
    Metadata(#[from] serde_json::Error),
    #[error("cargo metadata has no `resolve` graph (it was run with --no-deps)")]
    NoResolve,
}

/// `.ci/layering.toml`: `[crate.NAME]` tables.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rules {
    #[serde(rename = "crate", default)]
    pub crates: BTreeMap<String, Rule>,
}

/// What one crate may use and must never reach.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rule {
    /// Members of the workspace it may depend on directly; `None` leaves
    /// its direct dependencies on members unchecked.
    pub may: Option<Vec<String>>,
    /// Packages it must never reach through normal or build dependencies.
    #[serde(default)]
    pub never: Vec<String>,
}

impl Rules {
    pub fn parse(text: &str) -> Result<Self, Error> {
        Ok(toml::from_str(text)?)
    }
}

/// One broken rule.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Violation {
    /// A rule names a crate that is not a member of the workspace.
    UnknownCrate { krate: String },
    /// A direct dependency on a member that `may` does not list.
    NotAllowed { krate: String, dep: String },
    /// A package of `never` is reachable; `path` runs from the crate to it.
    Forbidden {
        krate: String,
        target: String,
        path: Vec<String>,
    },
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Violation::UnknownCrate { krate } => {
                write!(
                    f,
                    "{krate}: a rule names it, but it is not a member of the workspace"
                )
            }
            Violation::NotAllowed { krate, dep } => write!(
                f,
                "{krate} -> {dep}: a direct dependency its `may` list does not allow"
            ),
            Violation::Forbidden {
                krate,
                target,
                path,
            } => write!(
                f,
                "{}: {krate} must never depend on {target}",
                path.join(" -> ")
            ),
        }
    }
}

/// The resolved dependency graph, by package name, normal and build edges
/// only.
#[derive(Debug)]
pub struct Graph {
    /// Member name to package id.
    members: HashMap<String, String>,
    /// Package id to name.
    names: HashMap<String, String>,
    /// Package id to the ids it depends on (normal or build).
    edges: HashMap<String, Vec<String>>,
}

#[derive(Deserialize)]
struct Metadata {
    packages: Vec<Package>,
    workspace_members: Vec<String>,
    resolve: Option<Resolve>,
}

#[derive(Deserialize)]
struct Package {
    id: String,
    name: String,
}

#[derive(Deserialize)]
struct Resolve {
    nodes: Vec<Node>,
}

#[derive(Deserialize)]
struct Node {
    id: String,
    deps: Vec<NodeDep>,
}

#[derive(Deserialize)]
struct NodeDep {
    pkg: String,
    dep_kinds: Vec<DepKind>,
}

#[derive(Deserialize)]
struct DepKind {
    /// `null` for a normal dependency, "build" or "dev".
    kind: Option<String>,
}

impl Graph {
    /// Reads `cargo metadata --format-version 1` output.
    pub fn from_metadata(json: &str) -> Result<Self, Error> {
        let metadata: Metadata = serde_json::from_str(json)?;
        let resolve = metadata.resolve.ok_or(Error::NoResolve)?;
        let names: HashMap<String, String> = metadata
            .packages
            .into_iter()
            .map(|p| (p.id, p.name))
            .collect();
        let members = metadata
            .workspace_members
            .into_iter()
            .filter_map(|id| Some((names.get(&id)?.clone(), id)))
            .collect();
        let edges = resolve
            .nodes
            .into_iter()
            .map(|node| {
                let deps = node
                    .deps
                    .into_iter()
                    .filter(|d| d.dep_kinds.iter().any(|k| k.kind.as_deref() != Some("dev")))
                    .map(|d| d.pkg)
                    .collect();
                (node.id, deps)
            })
            .collect();
        Ok(Graph {
            members,
            names,
            edges,
        })
    }

    /// The name of a package id (every id of the graph has one).
    fn name<'a>(&'a self, id: &'a str) -> &'a str {
        self.names.get(id).map_or(id, String::as_str)
    }

    fn direct(&self, id: &str) -> impl Iterator<Item = &str> {
        self.edges
            .get(id)
            .into_iter()
            .flatten()
            .map(|d| self.name(d))
    }

    /// The shortest chain of names from `from` to a package named `target`.
    fn path_to(&self, from: &str, target: &str) -> Option<Vec<String>> {
        let mut parent: HashMap<&str, &str> = HashMap::new();
        let mut queue = VecDeque::from([from]);
        parent.insert(from, from);
        while let Some(id) = queue.pop_front() {
            if id != from && self.name(id) == target {
                let mut path = vec![self.name(id).to_string()];
                let mut at = id;
                while at != from {
                    at = parent[at];
                    path.push(self.name(at).to_string());
                }
                path.reverse();
                return Some(path);
            }
            for dep in self.edges.get(id).into_iter().flatten() {
                if !parent.contains_key(dep.as_str()) {
                    parent.insert(dep, id);
                    queue.push_back(dep);
                }
            }
        }
        None
    }
}

/// Every rule broken in `graph`, in the order of the rules.
pub fn check(graph: &Graph, rules: &Rules) -> Vec<Violation> {
    let mut violations = Vec::new();
    for (krate, rule) in &rules.crates {
        let Some(id) = graph.members.get(krate) else {
            violations.push(Violation::UnknownCrate {
                krate: krate.clone(),
            });
            continue;
        };
        if let Some(may) = &rule.may {
            let mut deps: Vec<&str> = graph
                .direct(id)
                .filter(|d| graph.members.contains_key(*d) && !may.iter().any(|m| m == d))
                .collect();
            deps.sort_unstable();
            deps.dedup();
            violations.extend(deps.into_iter().map(|dep| Violation::NotAllowed {
                krate: krate.clone(),
                dep: dep.to_string(),
            }));
        }
        for target in &rule.never {
            if let Some(path) = graph.path_to(id, target) {
                violations.push(Violation::Forbidden {
                    krate: krate.clone(),
                    target: target.clone(),
                    path,
                });
            }
        }
    }
    violations
}
