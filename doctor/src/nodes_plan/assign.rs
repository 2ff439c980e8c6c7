//! Which capture node ingests which camera.
//!
//! Cameras are dealt to nodes interleaved over the dome's rows and
//! azimuths, so that losing one node loses views spread evenly over the
//! dome, each with neighbours on other nodes, rather than one side or one
//! row of the face. The deal works on the cameras' positions only (never
//! their ids), so relabelling the cameras relabels the assignment and
//! nothing else.
//!
//! 1. **Sweep.** Each camera's direction from the dome centre gives an
//!    elevation and an azimuth. Cameras sorted by elevation fall into rows
//!    wherever two consecutive elevations are more than [`ROW_GAP_DEG`]
//!    apart; rows are swept bottom to top, each by azimuth.
//! 2. **Deal in rounds.** The sweep is cut into rounds of `nodes` cameras,
//!    and every node takes exactly one camera per round (the last round is
//!    short), so node sizes differ by at most one. Within a round each
//!    camera goes to the node, of those without a camera this round, whose
//!    nearest camera so far is farthest from it (ties to the lower node).
//!    The sweep's previous cameras are the camera's neighbours in its row
//!    and in the row below, so neighbours land on different nodes.

use lightstage_schemas::DomeCalibration;
use lightstage_schemas::dome::Camera;

/// Two cameras whose elevations differ by more than this sit in different
/// rows (the simulated dome's rows are 13.3 degrees apart; a real dome's
/// cameras in one row scatter by a degree or two).
pub const ROW_GAP_DEG: f64 = 4.0;
/// Most cameras one assignment deals: the deal compares every camera with
/// every camera dealt before it, so its work grows with the square.
pub const MAX_ASSIGN_CAMERAS: usize = 16_384;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AssignError {
    #[error("nodes: 0; at least 1 node is needed")]
    NoNodes,
    #[error("nodes: {nodes} for {cameras} cameras; at most one node per camera")]
    MoreNodesThanCameras { nodes: usize, cameras: usize },
    #[error("nodes: {nodes}; at most {limit} nodes")]
    TooManyNodes { nodes: usize, limit: usize },
    #[error("cameras: {count}; at most {limit} cameras are dealt in one assignment")]
    TooManyCameras { count: usize, limit: usize },
    #[error("cameras: {id} is not a camera of the dome")]
    UnknownCamera { id: u32 },
    #[error("cameras: {id} is listed twice")]
    DuplicateCamera { id: u32 },
}

/// The name of node `n` (1-based), as `devices.nodes` and `parts.json` use it.
pub fn node_name(n: usize) -> String {
    format!("node-{n}")
}

/// Unit vector from the dome centre to the camera; for a camera at the
/// centre itself, opposite its viewing direction.
pub fn direction(camera: &Camera) -> [f64; 3] {
    let p = camera.position_mm();
    let n = dot(p, p).sqrt();
    if n > 1e-9 {
        p.map(|c| c / n)
    } else {
        let f = camera.forward();
        let n = dot(f, f).sqrt().max(1e-300);
        f.map(|c| -c / n)
    }
}

/// Azimuth and elevation of a unit direction, degrees. Azimuth 0 is the
/// face (`+z`), positive towards the subject's left (`+x`), in (-180, 180];
/// elevation is positive up.
pub fn azimuth_elevation_deg(dir: [f64; 3]) -> (f64, f64) {
    let az = dir[0].atan2(dir[2]).to_degrees();
    let el = dir[1].clamp(-1.0, 1.0).asin().to_degrees();
    (az, el)
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Angle between two unit vectors, degrees.
pub fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    dot(a, b).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Checks the request and returns each camera's direction, in `cameras`'
/// order.
fn checked_directions(
    dome: &DomeCalibration,
    cameras: &[u32],
    nodes: usize,
) -> Result<Vec<[f64; 3]>, AssignError> {
    if nodes == 0 {
        return Err(AssignError::NoNodes);
    }
    if nodes > lightstage_schemas::nodes::MAX_NODES {
        return Err(AssignError::TooManyNodes {
            nodes,
            limit: lightstage_schemas::nodes::MAX_NODES,
        });
    }
    if cameras.len() > MAX_ASSIGN_CAMERAS {
        return Err(AssignError::TooManyCameras {
            count: cameras.len(),
            limit: MAX_ASSIGN_CAMERAS,
        });
    }
    if nodes > cameras.len() {
        return Err(AssignError::MoreNodesThanCameras {
            nodes,
            cameras: cameras.len(),
        });
    }
    let mut seen = std::collections::HashSet::with_capacity(cameras.len());
    cameras
        .iter()
        .map(|&id| {
            if !seen.insert(id) {
                return Err(AssignError::DuplicateCamera { id });
            }
            dome.camera(id)
                .map(direction)
                .ok_or(AssignError::UnknownCamera { id })
        })
        .collect()
}

/// Indices into `dirs` in sweep order: rows bottom to top, each by azimuth.
fn sweep_order(dirs: &[[f64; 3]]) -> Vec<usize> {
    let ae: Vec<(f64, f64)> = dirs.iter().map(|d| azimuth_elevation_deg(*d)).collect();
    let mut by_elevation: Vec<usize> = (0..dirs.len()).collect();
    by_elevation.sort_by(|&a, &b| {
        ae[a]
            .1
            .total_cmp(&ae[b].1)
            .then(ae[a].0.total_cmp(&ae[b].0))
    });
    let mut order = Vec::with_capacity(dirs.len());
    let mut row: Vec<usize> = Vec::new();
    let mut last_el = f64::NEG_INFINITY;
    for i in by_elevation {
        if ae[i].1 - last_el > ROW_GAP_DEG && !row.is_empty() {
            row.sort_by(|&a, &b| ae[a].0.total_cmp(&ae[b].0));
            order.append(&mut row);
        }
        last_el = ae[i].1;
        row.push(i);
    }
    row.sort_by(|&a, &b| ae[a].0.total_cmp(&ae[b].0));
    order.append(&mut row);
    order
}

/// Deals `cameras` of `dome` to `nodes` nodes named `node-1`..`node-N`,
/// interleaved over the dome's rows and azimuths (the module docs give the
/// rule). Each node's ids are sorted; every camera is under exactly one
/// node, and node sizes differ by at most one. Deterministic.
pub fn assign_cameras(
    dome: &DomeCalibration,
    cameras: &[u32],
    nodes: usize,
) -> Result<Vec<(String, Vec<u32>)>, AssignError> {
    let dirs = checked_directions(dome, cameras, nodes)?;
    let order = sweep_order(&dirs);
    // owner[k]: the node of the k-th camera of the sweep.
    let mut owner: Vec<usize> = Vec::with_capacity(order.len());
    // nearest[j]: cosine to node j's nearest camera (higher is nearer).
    let mut nearest = vec![0.0f64; nodes];
    let mut taken = vec![false; nodes];
    for (k, &i) in order.iter().enumerate() {
        if k % nodes == 0 {
            taken.fill(false);
        }
        nearest.fill(f64::NEG_INFINITY);
        for (&j, &node) in order[..k].iter().zip(&owner) {
            let c = dot(dirs[i], dirs[j]);
            if c > nearest[node] {
                nearest[node] = c;
            }
        }
        let mut best: Option<usize> = None;
        for node in (0..nodes).filter(|n| !taken[*n]) {
            if best.is_none_or(|b| nearest[node] < nearest[b]) {
                best = Some(node);
            }
        }
        // A round has at most `nodes` cameras, so a free node is left.
        let node = best.unwrap_or(0);
        taken[node] = true;
        owner.push(node);
    }
    let mut out: Vec<(String, Vec<u32>)> =
        (1..=nodes).map(|n| (node_name(n), Vec::new())).collect();
    for (&i, &node) in order.iter().zip(&owner) {
        out[node].1.push(cameras[i]);
    }
    for (_, ids) in &mut out {
        ids.sort_unstable();
    }
    Ok(out)
}

/// The naive split the deal is measured against: `cameras` cut in their
/// given order into `nodes` runs whose sizes differ by at most one.
pub fn contiguous_split(
    cameras: &[u32],
    nodes: usize,
) -> Result<Vec<(String, Vec<u32>)>, AssignError> {
    if nodes == 0 {
        return Err(AssignError::NoNodes);
    }
    if nodes > cameras.len() {
        return Err(AssignError::MoreNodesThanCameras {
            nodes,
            cameras: cameras.len(),
        });
    }
    let (base, extra) = (cameras.len() / nodes, cameras.len() % nodes);
    let mut start = 0;
    Ok((0..nodes)
        .map(|n| {
            let len = base + usize::from(n < extra);
            let ids = cameras[start..start + len].to_vec();
            start += len;
            (node_name(n + 1), ids)
        })
        .collect())
}

/// What losing one node costs in views.
#[derive(Debug, Clone, PartialEq)]
pub struct LossSpread {
    pub node: String,
    /// The largest angle from a lost camera to the nearest camera that is
    /// left: the widest hole in the views (180 when no camera is left).
    pub largest_hole_deg: f64,
    /// The mean of that angle over the lost cameras.
    pub mean_hole_deg: f64,
}

/// For each node of `assignment`, the holes its loss leaves: every lost
/// camera's angle to the nearest camera of the other nodes. Cameras under
/// no node are not counted. Ids not in the dome are skipped.
pub fn loss_spread(dome: &DomeCalibration, assignment: &[(String, Vec<u32>)]) -> Vec<LossSpread> {
    let dirs: Vec<Vec<[f64; 3]>> = assignment
        .iter()
        .map(|(_, ids)| {
            ids.iter()
                .filter_map(|id| dome.camera(*id).map(direction))
                .collect()
        })
        .collect();
    assignment
        .iter()
        .enumerate()
        .map(|(lost, (name, _))| {
            let holes: Vec<f64> = dirs[lost]
                .iter()
                .map(|d| {
                    let best_cos = dirs
                        .iter()
                        .enumerate()
                        .filter(|(n, _)| *n != lost)
                        .flat_map(|(_, v)| v.iter())
                        .map(|e| dot(*d, *e))
                        .fold(f64::NEG_INFINITY, f64::max);
                    if best_cos.is_finite() {
                        best_cos.clamp(-1.0, 1.0).acos().to_degrees()
                    } else {
                        180.0
                    }
                })
                .collect();
            let largest = holes.iter().copied().fold(0.0, f64::max);
            let mean = if holes.is_empty() {
                0.0
            } else {
                holes.iter().sum::<f64>() / holes.len() as f64
            };
            LossSpread {
                node: name.clone(),
                largest_hole_deg: largest,
                mean_hole_deg: mean,
            }
        })
        .collect()
}

/// The worst node to lose: the largest hole and the largest mean hole over
/// every node of `assignment`.
pub fn worst_loss(dome: &DomeCalibration, assignment: &[(String, Vec<u32>)]) -> (f64, f64) {
    loss_spread(dome, assignment)
        .iter()
        .fold((0.0, 0.0), |(l, m), s| {
            (l.max(s.largest_hole_deg), m.max(s.mean_hole_deg))
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use lightstage_schemas::SimDomeSpec;

    fn sim() -> DomeCalibration {
        DomeCalibration::simulated(&SimDomeSpec::default())
    }

    fn ids(dome: &DomeCalibration) -> Vec<u32> {
        dome.cameras.iter().map(|c| c.id).collect()
    }

    #[test]
    fn every_camera_is_under_exactly_one_node_and_sizes_differ_by_at_most_one() {
        let dome = sim();
        let all = ids(&dome);
        for nodes in [1, 2, 3, 4, 7, 13, 70, 140] {
            let a = assign_cameras(&dome, &all, nodes).unwrap();
            assert_eq!(a.len(), nodes);
            let names: Vec<&str> = a.iter().map(|(n, _)| n.as_str()).collect();
            let want: Vec<String> = (1..=nodes).map(node_name).collect();
            assert_eq!(names, want);
            let mut dealt: Vec<u32> = a.iter().flat_map(|(_, v)| v.iter().copied()).collect();
            dealt.sort_unstable();
            assert_eq!(dealt, all, "{nodes} nodes");
            let sizes: Vec<usize> = a.iter().map(|(_, v)| v.len()).collect();
            let (lo, hi) = (sizes.iter().min().unwrap(), sizes.iter().max().unwrap());
            assert!(hi - lo <= 1, "{nodes} nodes: sizes {sizes:?}");
            for (_, v) in &a {
                assert!(v.windows(2).all(|w| w[0] < w[1]), "sorted ids");
            }
        }
    }

    #[test]
    fn a_subset_of_cameras_is_dealt_alone() {
        let dome = sim();
        let some: Vec<u32> = (0..140).filter(|i| i % 3 != 0).collect();
        let a = assign_cameras(&dome, &some, 4).unwrap();
        let mut dealt: Vec<u32> = a.iter().flat_map(|(_, v)| v.iter().copied()).collect();
        dealt.sort_unstable();
        assert_eq!(dealt, some);
    }

    #[test]
    fn the_deal_is_deterministic() {
        let dome = sim();
        let all = ids(&dome);
        assert_eq!(
            assign_cameras(&dome, &all, 3).unwrap(),
            assign_cameras(&dome, &all, 3).unwrap()
        );
        // The order the ids are given in does not matter either.
        let mut rev = all.clone();
        rev.reverse();
        assert_eq!(
            assign_cameras(&dome, &rev, 3).unwrap(),
            assign_cameras(&dome, &all, 3).unwrap()
        );
    }

    /// Each camera's angle to its nearest neighbour on the dome.
    fn neighbour_spacing_deg(dome: &DomeCalibration) -> Vec<f64> {
        let dirs: Vec<[f64; 3]> = dome.cameras.iter().map(direction).collect();
        dirs.iter()
            .enumerate()
            .map(|(i, d)| {
                dirs.iter()
                    .enumerate()
                    .filter(|(j, _)| *j != i)
                    .map(|(_, e)| angle_deg(*d, *e))
                    .fold(f64::MAX, f64::min)
            })
            .collect()
    }

    /// The sim dome's ids run row by row from the bottom, so a naive split
    /// of the ids hands node-1 the bottom rows; a split by azimuth hands
    /// each node one side of the face. The criterion: losing a node, the
    /// angle from each lost camera to the nearest camera left. No
    /// assignment does better than each camera's nearest-neighbour angle,
    /// and the interleaved deal meets that bound on the sim dome for 2 to 6
    /// nodes (worst hole 11.0 degrees, the dome's widest spacing; mean
    /// 10.6). For 2 to 4 nodes the naive splits' worst holes are over three
    /// times as wide (36.6 to 114 degrees) and their mean holes over 1/0.6
    /// times (20.0 to 55.8); past 4 a contiguous share thins towards one
    /// row and the margin shrinks (26.9 degrees by id at 6 nodes).
    #[test]
    fn losing_a_node_loses_spread_views_not_one_side_of_the_face() {
        let dome = sim();
        let all = ids(&dome);
        let mut by_azimuth = all.clone();
        by_azimuth.sort_by(|a, b| {
            let az = |id: &u32| azimuth_elevation_deg(direction(dome.camera(*id).unwrap())).0;
            az(a).total_cmp(&az(b))
        });
        let spacing = neighbour_spacing_deg(&dome);
        let worst_spacing = spacing.iter().copied().fold(0.0, f64::max);
        let mean_spacing = spacing.iter().sum::<f64>() / spacing.len() as f64;
        for nodes in 2..=6 {
            let (dealt, dealt_mean) =
                worst_loss(&dome, &assign_cameras(&dome, &all, nodes).unwrap());
            let (by_id, by_id_mean) = worst_loss(&dome, &contiguous_split(&all, nodes).unwrap());
            let (by_az, by_az_mean) =
                worst_loss(&dome, &contiguous_split(&by_azimuth, nodes).unwrap());
            let why = format!(
                "{nodes} nodes: largest hole {dealt:.1} / {by_id:.1} / {by_az:.1} deg, mean \
                 {dealt_mean:.1} / {by_id_mean:.1} / {by_az_mean:.1} deg (interleaved / by id / \
                 by azimuth); dome spacing worst {worst_spacing:.1}, mean {mean_spacing:.1} deg"
            );
            eprintln!("{why}");
            // At the bound (and the next test checks it camera by camera).
            assert!(dealt <= worst_spacing + 1e-9, "{why}");
            if nodes > 4 {
                // A contiguous share thins towards one row as nodes grow,
                // so the naive holes shrink towards the row spacing.
                assert!(dealt < by_id.min(by_az), "{why}");
                continue;
            }
            // Against the naive splits, by a stated margin.
            assert!(dealt < by_id.min(by_az) / 3.0, "{why}");
            assert!(dealt_mean < 0.6 * by_id_mean.min(by_az_mean), "{why}");
        }
    }

    /// Neighbours go to different nodes: no camera shares a node with its
    /// nearest neighbour, so every lost camera's hole is its own
    /// nearest-neighbour angle, the least any assignment can leave.
    #[test]
    fn no_camera_shares_a_node_with_its_nearest_neighbour() {
        let dome = sim();
        let all = ids(&dome);
        for nodes in 2..=6 {
            let a = assign_cameras(&dome, &all, nodes).unwrap();
            let node_of = |id: u32| a.iter().position(|(_, v)| v.contains(&id)).unwrap();
            for c in &dome.cameras {
                let d = direction(c);
                let nearest = dome
                    .cameras
                    .iter()
                    .filter(|o| o.id != c.id)
                    .min_by(|x, y| {
                        angle_deg(d, direction(x)).total_cmp(&angle_deg(d, direction(y)))
                    })
                    .unwrap();
                assert_ne!(
                    node_of(c.id),
                    node_of(nearest.id),
                    "{nodes} nodes: camera {} and its nearest neighbour {}",
                    c.id,
                    nearest.id
                );
            }
        }
    }

    /// The deal reads positions, not ids: relabelling the cameras relabels
    /// the assignment.
    #[test]
    fn relabelled_cameras_get_the_same_deal() {
        let dome = sim();
        let mut shuffled = dome.clone();
        // A fixed permutation of the ids: 37 is coprime with 140.
        let relabel = |id: u32| (id * 37 + 11) % 140;
        for c in &mut shuffled.cameras {
            c.id = relabel(c.id);
        }
        let a = assign_cameras(&dome, &ids(&dome), 3).unwrap();
        // Given in ascending id order, which is no longer the sweep's.
        let mut sorted = ids(&shuffled);
        sorted.sort_unstable();
        let b = assign_cameras(&shuffled, &sorted, 3).unwrap();
        for ((na, va), (nb, vb)) in a.iter().zip(&b) {
            assert_eq!(na, nb);
            let mut mapped: Vec<u32> = va.iter().map(|id| relabel(*id)).collect();
            mapped.sort_unstable();
            assert_eq!(&mapped, vb);
        }
    }

    /// A dome without rows: cameras on the 460 lights' Fibonacci lattice,
    /// whose elevations are all closer than the row gap, so the sweep is
    /// one row by azimuth and the nearest-camera rule does the spreading.
    /// Widest holes for 2, 3, 5 and 8 nodes: 11.5, 9.1, 9.7 and 9.1
    /// degrees, against a widest spacing of 9.0 (two nodes cannot colour a
    /// lattice so that no neighbours match), and 37 to 82 degrees split by
    /// elevation.
    #[test]
    fn a_dome_without_rows_is_still_dealt_evenly_and_spread() {
        let sim = sim();
        let mut dome = sim.clone();
        dome.cameras = sim
            .lights
            .iter()
            .map(|l| {
                let mut c = sim.cameras[0].clone();
                c.id = 1000 + l.id;
                let p = l.position_mm;
                c.camera_from_world = [
                    [1.0, 0.0, 0.0, -p[0]],
                    [0.0, 1.0, 0.0, -p[1]],
                    [0.0, 0.0, 1.0, -p[2]],
                    [0.0, 0.0, 0.0, 1.0],
                ];
                c
            })
            .collect();
        let all = ids(&dome);
        let spacing = neighbour_spacing_deg(&dome).into_iter().fold(0.0, f64::max);
        let mut by_elevation = all.clone();
        by_elevation.sort_by(|a, b| {
            let el = |id: &u32| azimuth_elevation_deg(direction(dome.camera(*id).unwrap())).1;
            el(a).total_cmp(&el(b))
        });
        for nodes in [2, 3, 5, 8] {
            let a = assign_cameras(&dome, &all, nodes).unwrap();
            let sizes: Vec<usize> = a.iter().map(|(_, v)| v.len()).collect();
            assert!(sizes.iter().max().unwrap() - sizes.iter().min().unwrap() <= 1);
            let (dealt, _) = worst_loss(&dome, &a);
            let (naive, _) = worst_loss(&dome, &contiguous_split(&by_elevation, nodes).unwrap());
            eprintln!(
                "{nodes} nodes: largest hole {dealt:.1} deg interleaved, {naive:.1} by elevation, spacing {spacing:.1}"
            );
            assert!(
                dealt <= 1.5 * spacing,
                "{nodes} nodes: {dealt:.1} against spacing {spacing:.1}"
            );
            assert!(
                dealt < naive / 2.0,
                "{nodes} nodes: {dealt:.1} against {naive:.1}"
            );
        }
    }

    #[test]
    fn bad_requests_are_typed_errors() {
        let dome = sim();
        let all = ids(&dome);
        assert_eq!(assign_cameras(&dome, &all, 0), Err(AssignError::NoNodes));
        assert_eq!(
            assign_cameras(&dome, &all[..5], 6),
            Err(AssignError::MoreNodesThanCameras {
                nodes: 6,
                cameras: 5
            })
        );
        assert_eq!(
            assign_cameras(&dome, &[1, 2, 1], 2),
            Err(AssignError::DuplicateCamera { id: 1 })
        );
        assert_eq!(
            assign_cameras(&dome, &[1, 999], 2),
            Err(AssignError::UnknownCamera { id: 999 })
        );
        assert_eq!(
            assign_cameras(&dome, &all, 2000),
            Err(AssignError::TooManyNodes {
                nodes: 2000,
                limit: 1024
            })
        );
        let many = vec![0u32; MAX_ASSIGN_CAMERAS + 1];
        assert_eq!(
            assign_cameras(&dome, &many, 2),
            Err(AssignError::TooManyCameras {
                count: MAX_ASSIGN_CAMERAS + 1,
                limit: MAX_ASSIGN_CAMERAS
            })
        );
        let msg = AssignError::MoreNodesThanCameras {
            nodes: 6,
            cameras: 5,
        }
        .to_string();
        assert!(
            msg.contains("nodes: 6") && msg.contains("5 cameras"),
            "{msg}"
        );
    }

    #[test]
    fn the_contiguous_split_is_what_it_says() {
        let a = contiguous_split(&[5, 6, 7, 8, 9], 2).unwrap();
        assert_eq!(a[0], ("node-1".to_string(), vec![5, 6, 7]));
        assert_eq!(a[1], ("node-2".to_string(), vec![8, 9]));
    }
}
