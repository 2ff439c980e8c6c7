//! The spatial structure of a session's lights: strata and groups.
//!
//! Both come from one rule, recursive bisection by target sizes: a set of
//! directions is sorted along its principal axis and cut where the first half
//! of the target sizes ends, and each side is cut again the same way. The
//! cells are compact (each is a contiguous slab of its parent) and their sizes
//! are exactly the targets, which is what "near-equal strata" and "groups of
//! exactly k" need. Everything here is a function of the dome and the
//! session's light subset only, never of the seed.

use crate::geom::{Vec3, angle, dot, mean_direction, principal_axis};

/// Splits `items` (indexes into `dirs`) into cells of exactly `sizes`.
pub(crate) fn bisect(items: &[usize], dirs: &[Vec3], sizes: &[usize]) -> Vec<Vec<usize>> {
    debug_assert_eq!(items.len(), sizes.iter().sum::<usize>());
    if sizes.len() <= 1 {
        return vec![items.to_vec()];
    }
    let (left, right) = sizes.split_at(sizes.len() / 2);
    let cut: usize = left.iter().sum();
    let points: Vec<Vec3> = items.iter().map(|&i| dirs[i]).collect();
    let axis = principal_axis(&points);
    let mut sorted: Vec<(f64, usize)> = items.iter().map(|&i| (dot(dirs[i], axis), i)).collect();
    sorted.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let ordered: Vec<usize> = sorted.into_iter().map(|(_, i)| i).collect();
    let mut cells = bisect(&ordered[..cut], dirs, left);
    cells.extend(bisect(&ordered[cut..], dirs, right));
    cells
}

/// `total` split into `parts` integers that differ by at most one, larger first.
pub(crate) fn near_equal(total: usize, parts: usize) -> Vec<usize> {
    (0..parts)
        .map(|p| total / parts + usize::from(p < total % parts))
        .collect()
}

/// Lights in strata, each stratum near-equal in size.
pub(crate) fn light_strata(dirs: &[Vec3], strata: usize) -> Vec<Vec<usize>> {
    let all: Vec<usize> = (0..dirs.len()).collect();
    bisect(&all, dirs, &near_equal(dirs.len(), strata))
}

/// Groups of exactly `k` lights, and the strata as lists of group indexes.
///
/// Remainder rule: with `n = q k + r`, `0 < r < k`, there are `q + 1` groups.
/// The last one holds the `r` left-over lights of the last stratum plus the
/// `k - r` other lights nearest (in angle) to their centroid, which
/// therefore belong to two groups and are lit twice per cycle.
pub(crate) struct GroupLayout {
    pub(crate) groups: Vec<Vec<usize>>,
    pub(crate) strata: Vec<Vec<usize>>,
}

pub(crate) fn group_layout(dirs: &[Vec3], k: usize, strata: usize) -> GroupLayout {
    let n = dirs.len();
    let (full, rem) = (n / k, n % k);
    let group_count = full + usize::from(rem > 0);
    let strata = strata.min(group_count).max(1);
    let groups_per_stratum = near_equal(group_count, strata);
    // The partial group, if any, goes to the last stratum.
    let mut light_sizes: Vec<usize> = groups_per_stratum.iter().map(|g| g * k).collect();
    if rem > 0 {
        *light_sizes.last_mut().expect("at least one stratum") -= k - rem;
    }
    let all: Vec<usize> = (0..n).collect();
    let cells = bisect(&all, dirs, &light_sizes);
    let mut groups = Vec::with_capacity(group_count);
    let mut strata_groups = Vec::with_capacity(strata);
    for (s, cell) in cells.iter().enumerate() {
        let partial = rem > 0 && s + 1 == cells.len();
        let mut sizes = vec![k; groups_per_stratum[s] - usize::from(partial)];
        if partial {
            sizes.push(rem);
        }
        let first = groups.len();
        let mut cell_groups = bisect(cell, dirs, &sizes);
        if partial {
            let short = cell_groups.last_mut().expect("the partial group");
            let centre = mean_direction(short.iter().map(|&i| dirs[i])).unwrap_or(dirs[short[0]]);
            let mut others: Vec<usize> = (0..n).filter(|i| !short.contains(i)).collect();
            others.sort_by(|&a, &b| {
                angle(dirs[a], centre)
                    .total_cmp(&angle(dirs[b], centre))
                    .then(a.cmp(&b))
            });
            short.extend(others.into_iter().take(k - rem));
        }
        for g in &mut cell_groups {
            g.sort_unstable();
        }
        groups.extend(cell_groups);
        strata_groups.push((first..groups.len()).collect());
    }
    GroupLayout {
        groups,
        strata: strata_groups,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lightstage_schemas::{DomeCalibration, SimDomeSpec};

    fn dirs(n: u32) -> Vec<Vec3> {
        DomeCalibration::simulated(&SimDomeSpec {
            lights: n,
            cameras: 0,
            ..Default::default()
        })
        .lights
        .iter()
        .map(|l| crate::geom::unit(l.position_mm).unwrap())
        .collect()
    }

    #[test]
    fn strata_are_near_equal_and_disjoint() {
        let d = dirs(460);
        let s = light_strata(&d, 8);
        let sizes: Vec<usize> = s.iter().map(Vec::len).collect();
        assert_eq!(sizes.iter().sum::<usize>(), 460);
        assert!(sizes.iter().all(|&n| n == 57 || n == 58), "{sizes:?}");
        let mut all: Vec<usize> = s.concat();
        all.sort_unstable();
        assert_eq!(all, (0..460).collect::<Vec<_>>());
    }

    #[test]
    fn groups_have_exactly_k_and_cover_every_light() {
        for (n, k) in [(460, 5), (460, 10), (460, 7), (37, 4), (10, 10)] {
            let d = dirs(n);
            let layout = group_layout(&d, k, 8);
            assert_eq!(layout.groups.len(), (n as usize).div_ceil(k));
            assert!(layout.groups.iter().all(|g| g.len() == k), "n={n} k={k}");
            let mut covered: Vec<usize> = layout.groups.concat();
            covered.sort_unstable();
            covered.dedup();
            assert_eq!(covered.len(), n as usize);
            let mut in_strata: Vec<usize> = layout.strata.concat();
            in_strata.sort_unstable();
            assert_eq!(in_strata, (0..layout.groups.len()).collect::<Vec<_>>());
        }
    }

    #[test]
    fn groups_are_spatially_compact() {
        // Every group of 5 fits in a cap far smaller than the dome: its
        // lights lie within 25 degrees of the group's centroid (neighbouring
        // lights of the 460 dome are ~9 degrees apart).
        let d = dirs(460);
        let layout = group_layout(&d, 5, 8);
        let mut worst: f64 = 0.0;
        for g in &layout.groups {
            let c = mean_direction(g.iter().map(|&i| d[i])).unwrap();
            for &i in g {
                worst = worst.max(angle(d[i], c).to_degrees());
            }
        }
        assert!(
            worst < 25.0,
            "a group spreads {worst} degrees from its centroid"
        );
    }
}
