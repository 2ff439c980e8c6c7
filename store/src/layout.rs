//! Where a take's files go in the bucket (the contract of
//! `docs/storage.md`).
//!
//! ```text
//! PREFIX/<take-id>/take.json, steps.jsonl, ...   the controller's files (or a one-directory take's)
//! PREFIX/<take-id>/cameras/<id>.raw|.idx         every part's camera files (ids do not collide)
//! PREFIX/<take-id>/parts/<part>/...              a node part's other files
//! PREFIX/<take-id>/objects.<part>.json           each pusher's manifest, after its objects
//! PREFIX/<take-id>/objects.json                  the merged manifest: the take is complete
//! ```

use lightstage_schemas::nodes::CONTROLLER_PART;

/// The merged manifest.
pub const OBJECTS_FILE: &str = "objects.json";
/// Directory of the node parts' own files.
pub const PARTS_DIR: &str = "parts";
/// Largest manifest read (a 140-camera take has about 300 objects).
pub const MAX_MANIFEST_BYTES: u64 = 64 << 20;

/// The key, relative to the take's prefix, of `rel` in `part`'s directory
/// (`None`: the controller's, or a one-directory take's).
pub fn object_key(part: Option<&str>, rel: &str) -> String {
    match part {
        Some(name) if !rel.starts_with("cameras/") => format!("{PARTS_DIR}/{name}/{rel}"),
        _ => rel.to_owned(),
    }
}

/// `objects.<name>.json`: one pusher's manifest.
pub fn part_manifest_key(part: Option<&str>) -> String {
    format!("objects.{}.json", part.unwrap_or(CONTROLLER_PART))
}

/// Files of a take directory that are never pushed: dot files (the
/// writer's `.reserve` space), temporaries (`*.tmp`, a pull's
/// `*.pulling`) and manifests at the top (a pulled take's
/// `objects.json`), which the push writes itself.
pub fn is_pushed(rel: &str) -> bool {
    let name = rel.rsplit('/').next().unwrap_or(rel);
    let top = !rel.contains('/');
    !(name.starts_with('.')
        || name.ends_with(".tmp")
        || name.ends_with(".pulling")
        || (top && name.starts_with("objects.") && name.ends_with(".json")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_node_part_shares_the_camera_files_and_keeps_its_own_others() {
        assert_eq!(object_key(None, "take.json"), "take.json");
        assert_eq!(object_key(None, "cameras/3.raw"), "cameras/3.raw");
        assert_eq!(object_key(Some("n1"), "cameras/3.raw"), "cameras/3.raw");
        assert_eq!(
            object_key(Some("n1"), "steps.jsonl"),
            "parts/n1/steps.jsonl"
        );
        assert_eq!(part_manifest_key(None), "objects.controller.json");
        assert_eq!(part_manifest_key(Some("n1")), "objects.n1.json");
    }

    #[test]
    fn reserve_files_temporaries_and_manifests_are_not_pushed() {
        for rel in ["take.json", "cameras/0.raw", "parts.json", "x/objects.json"] {
            assert!(is_pushed(rel), "{rel}");
        }
        for rel in [
            ".reserve",
            ".reserve-journal",
            "take.json.tmp",
            "patterns.json.tmp",
            "cameras/0.raw.pulling",
            "objects.json",
            "objects.n1.json",
        ] {
            assert!(!is_pushed(rel), "{rel}");
        }
    }
}
