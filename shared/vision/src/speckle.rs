//! The speckle filter of a disparity map: isolated patches of disparity are mismatches
//! far more often than small objects (the orbital DEM's filter and the rover's).

use rayon::prelude::*;

use crate::image::FloatMap;

/// Removes 4-connected components (neighbours within 1 px of disparity) smaller than
/// `min_size` pixels; returns how many pixels were removed. Bands of rows are flood-filled
/// in parallel (each component of a band labelled by its first pixel), the labels that
/// meet across band boundaries joined (union-find), then the small components removed:
/// the same components as one flood fill of the whole map, whatever the bands.
pub fn remove_small_components(disp: &mut FloatMap, min_size: usize) -> usize {
    const NONE: u32 = u32::MAX;
    let (w, h) = (disp.width, disp.height);
    if w == 0 || h == 0 {
        return 0;
    }
    let linked = |a: f32, b: f32| a.is_finite() && b.is_finite() && (a - b).abs() <= 1.0;
    let band = h.div_ceil(4 * rayon::current_num_threads().max(1)).max(16);
    let data = &disp.data;
    // Per band: each pixel's component, numbered in the band from 0, and their sizes.
    let mut label = vec![NONE; w * h];
    let sizes: Vec<Vec<u32>> = label
        .par_chunks_mut(band * w)
        .enumerate()
        .map(|(k, lab)| {
            let base = k * band * w;
            let n = lab.len();
            let mut stack = Vec::new();
            let mut sizes = Vec::new();
            for start in 0..n {
                if lab[start] != NONE || !data[base + start].is_finite() {
                    continue;
                }
                let id = sizes.len() as u32;
                lab[start] = id;
                stack.push(start);
                let mut count = 0u32;
                while let Some(i) = stack.pop() {
                    count += 1;
                    let (x, d) = (i % w, data[base + i]);
                    let mut visit = |j: usize| {
                        if lab[j] == NONE && linked(data[base + j], d) {
                            lab[j] = id;
                            stack.push(j);
                        }
                    };
                    if x > 0 {
                        visit(i - 1);
                    }
                    if x + 1 < w {
                        visit(i + 1);
                    }
                    if i >= w {
                        visit(i - w);
                    }
                    if i + w < n {
                        visit(i + w);
                    }
                }
                sizes.push(count);
            }
            sizes
        })
        .collect();
    // Components numbered over the whole map: band `k`'s from `first[k]`.
    let mut first = vec![0u32; sizes.len() + 1];
    for (k, s) in sizes.iter().enumerate() {
        first[k + 1] = first[k] + s.len() as u32;
    }
    let global = |i: usize| first[i / w / band] + label[i];
    // Join the components across the band boundaries (roots: the smallest number).
    fn find(parent: &mut [u32], mut a: u32) -> u32 {
        while parent[a as usize] != a {
            let up = parent[parent[a as usize] as usize];
            parent[a as usize] = up;
            a = up;
        }
        a
    }
    let mut parent: Vec<u32> = (0..first[sizes.len()]).collect();
    for y in (band..h).step_by(band) {
        for x in 0..w {
            let (i, j) = ((y - 1) * w + x, y * w + x);
            if linked(data[i], data[j]) {
                let (a, b) = (find(&mut parent, global(i)), find(&mut parent, global(j)));
                if a != b {
                    parent[a.max(b) as usize] = a.min(b);
                }
            }
        }
    }
    // Sizes at the roots, then whether each component is small.
    let mut total = vec![0u32; parent.len()];
    for (c, &n) in sizes.iter().flatten().enumerate() {
        let root = find(&mut parent, c as u32);
        total[root as usize] += n;
    }
    let small: Vec<bool> =
        (0..parent.len()).map(|c| (total[find(&mut parent, c as u32) as usize] as usize) < min_size).collect();
    disp.data
        .par_chunks_mut(w)
        .enumerate()
        .map(|(y, row)| {
            let mut removed = 0;
            for (x, d) in row.iter_mut().enumerate() {
                let i = y * w + x;
                if label[i] != NONE && small[global(i) as usize] {
                    *d = f32::NAN;
                    removed += 1;
                }
            }
            removed
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_components_go_and_large_ones_stay() {
        let mut d = FloatMap::filled(10, 10, f32::NAN);
        for y in 0..5 {
            for x in 0..5 {
                d.set(x, y, 3.0 + 0.1 * x as f32);
            }
        }
        d.set(8, 8, 3.0);
        d.set(8, 9, 3.5);
        // A jump of more than 1 px splits a component.
        d.set(4, 4, 9.0);
        let removed = remove_small_components(&mut d, 5);
        assert_eq!(removed, 3);
        assert_eq!(d.count_finite(), 24);
    }

    /// The banded components are those of one flood fill of the whole map, across many
    /// band boundaries (a map of small patches, steps and holes).
    #[test]
    fn banded_components_match_one_flood_fill() {
        let (w, h) = (37, 300);
        let mut seed = 12345u64;
        let mut next = move || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 33) as f32 / (1u64 << 31) as f32
        };
        let map = FloatMap::from_fn(w, h, |_, _| {
            let u = next();
            if u < 0.25 { f32::NAN } else { (4.0 * next()).floor() * 0.9 }
        });
        // Reference: one flood fill of the whole map.
        let mut reference = map.clone();
        let mut seen = vec![false; w * h];
        let mut removed_ref = 0;
        for s in 0..w * h {
            if seen[s] || !map.data[s].is_finite() {
                continue;
            }
            seen[s] = true;
            let (mut stack, mut members) = (vec![s], vec![]);
            while let Some(i) = stack.pop() {
                members.push(i);
                let (x, y) = (i % w, i / w);
                let near = [
                    (x > 0).then(|| i - 1),
                    (x + 1 < w).then(|| i + 1),
                    (y > 0).then(|| i - w),
                    (y + 1 < h).then(|| i + w),
                ];
                for j in near.into_iter().flatten() {
                    if !seen[j] && map.data[j].is_finite() && (map.data[j] - map.data[i]).abs() <= 1.0 {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
            if members.len() < 6 {
                removed_ref += members.len();
                for &i in &members {
                    reference.data[i] = f32::NAN;
                }
            }
        }
        let mut got = map.clone();
        let removed = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap()
            .install(|| remove_small_components(&mut got, 6));
        assert!(removed_ref > 100 && removed_ref < w * h / 2, "{removed_ref}");
        assert_eq!(removed, removed_ref);
        let bits = |m: &FloatMap| m.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&got), bits(&reference));
    }
}
