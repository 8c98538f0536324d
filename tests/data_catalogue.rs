//! Procedural catalogue: every default instance builds, is watertight and valid, has
//! real-world size and its parts; determinism; the unlabelled-mesh rules recover the
//! catalogue's own labels.

use std::collections::HashMap;

use mechknow::data::catalogue::{
    catalogue, cup_has_handle, food_kind, function_parts, grasp_parts, instance, CatalogueCounts,
};
use mechknow::data::rules::label_parts;
use mechknow::data::surface::{surface_centroid, triangle_areas};
use mechknow::data::validate::{bounds, is_watertight, signed_volume, validate_mesh};
use mechknow::data::{Category, Mesh, Part};

fn extents(mesh: &Mesh) -> [f64; 3] {
    let (lo, hi) = bounds(mesh);
    [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]]
}

fn part_area(mesh: &Mesh) -> HashMap<Part, f64> {
    let mut out = HashMap::new();
    for (a, p) in triangle_areas(mesh).iter().zip(&mesh.triangle_parts) {
        *out.entry(*p).or_insert(0.0) += a;
    }
    out
}

#[test]
fn default_catalogue_builds_valid_watertight_meshes() {
    let counts = CatalogueCounts::default();
    assert_eq!(counts.total(), 146);
    let start = std::time::Instant::now();
    let all = catalogue(&counts, 42).unwrap();
    eprintln!(
        "built {} instances in {:.3} s",
        all.len(),
        start.elapsed().as_secs_f64()
    );
    assert_eq!(all.len(), 146);
    let mut triangles = Vec::new();
    let mut index_in_category: HashMap<Category, usize> = HashMap::new();
    for mesh in &all {
        let index = {
            let i = index_in_category.entry(mesh.category).or_default();
            *i += 1;
            *i - 1
        };
        assert_eq!(mesh.name, format!("{}_{index:03}", mesh.category.name()));
        validate_mesh(mesh).unwrap();
        assert!(is_watertight(mesh), "{} is not watertight", mesh.name);
        assert!(
            signed_volume(mesh) > 0.0,
            "{}: normals point inward",
            mesh.name
        );
        assert!(mesh.positions.iter().flatten().all(|v| v.is_finite()));
        triangles.push(mesh.triangles.len());
        assert!(
            (2_000..=20_000).contains(&mesh.triangles.len()),
            "{}: {} triangles",
            mesh.name,
            mesh.triangles.len()
        );
        // Origin at the surface centroid.
        let c = surface_centroid(mesh).unwrap();
        assert!(
            c.iter().all(|v| v.abs() < 1e-5),
            "{}: centroid {c:?}",
            mesh.name
        );

        let [x, y, z] = extents(mesh);
        let areas = part_area(mesh);
        let has = |p: Part| areas.get(&p).copied().unwrap_or(0.0) > 0.0;
        let name = &mesh.name;
        match mesh.category {
            Category::Bottle => {
                assert!((0.18..=0.30).contains(&z), "{name}: height {z}");
                assert!(x < z && y < z, "{name}: not upright");
                for p in [Part::Body, Part::Shoulder, Part::Neck, Part::Mouth] {
                    assert!(has(p), "{name}: no {p:?}");
                }
            }
            Category::Cup => {
                assert!((0.08..=0.12).contains(&z), "{name}: height {z}");
                assert!(has(Part::Mouth) && has(Part::Body), "{name}");
                assert_eq!(has(Part::Handle), cup_has_handle(index), "{name}");
                if cup_has_handle(index) {
                    assert!(
                        x > y + 0.015,
                        "{name}: handle does not stick out ({x} vs {y})"
                    );
                }
            }
            Category::Bowl => {
                assert!((0.12..=0.20).contains(&x.max(y)), "{name}: diameter {x}");
                assert!(z < x, "{name}");
                assert!(has(Part::Mouth) && has(Part::Body), "{name}");
            }
            Category::Plate => {
                assert!((0.18..=0.28).contains(&x.max(y)), "{name}: diameter {x}");
                assert!(z < 0.06, "{name}: height {z}");
                assert!(has(Part::SupportSurface) && has(Part::Other), "{name}");
            }
            Category::Hammer => {
                assert!((0.25..=0.35).contains(&x), "{name}: length {x}");
                assert!(has(Part::Head) && has(Part::Handle), "{name}");
            }
            Category::Food => {
                let largest = x.max(y).max(z);
                assert!((0.05..=0.10).contains(&largest), "{name}: size {largest}");
                assert!(areas.keys().all(|p| *p == Part::Body), "{name}");
            }
        }
        for p in function_parts(mesh.category) {
            assert!(has(*p), "{name}: no function part {p:?}");
        }
        assert!(
            grasp_parts(mesh.category).is_empty()
                || grasp_parts(mesh.category).iter().any(|p| has(*p)),
            "{name}: no grasp part"
        );
    }
    triangles.sort();
    eprintln!(
        "triangles per instance: min {} median {} max {}",
        triangles[0],
        triangles[triangles.len() / 2],
        triangles[triangles.len() - 1]
    );
}

#[test]
fn instances_are_deterministic_and_vary() {
    for category in Category::ALL {
        let a = instance(category, 3, 7).unwrap();
        assert_eq!(a, instance(category, 3, 7).unwrap(), "{category}");
        assert_ne!(
            a.positions,
            instance(category, 3, 8).unwrap().positions,
            "{category}"
        );
        assert_ne!(
            a.positions,
            instance(category, 4, 7).unwrap().positions,
            "{category}"
        );
    }
}

#[test]
fn food_is_not_all_spheres() {
    let mut ratios: HashMap<&str, Vec<f64>> = HashMap::new();
    for index in 0..18 {
        let mesh = instance(Category::Food, index, 1).unwrap();
        let mut e = extents(&mesh);
        e.sort_by(f64::total_cmp);
        ratios
            .entry(food_kind(index))
            .or_default()
            .push(e[2] / e[0]);
    }
    let mean = |k: &str| ratios[k].iter().sum::<f64>() / ratios[k].len() as f64;
    eprintln!(
        "largest/smallest extent: {:?}",
        ratios.keys().map(|k| (*k, mean(k))).collect::<Vec<_>>()
    );
    assert!(mean("orange") < 1.15, "orange {}", mean("orange"));
    for elongated in ["lemon", "pear", "potato"] {
        assert!(mean(elongated) > 1.25, "{elongated} {}", mean(elongated));
    }
    assert!(
        mean("tomato") > 1.15,
        "tomato is not flattened: {}",
        mean("tomato")
    );
}

#[test]
fn grasp_convention() {
    assert_eq!(grasp_parts(Category::Bottle), [Part::Body]);
    assert_eq!(grasp_parts(Category::Cup)[0], Part::Handle);
    assert_eq!(grasp_parts(Category::Hammer), [Part::Handle]);
    assert_eq!(grasp_parts(Category::Food), [Part::Body]);
}

/// Area-weighted intersection over union of `part` between truth and rule labels.
fn iou(mesh: &Mesh, truth: &[Part], part: Part) -> f64 {
    let areas = triangle_areas(mesh);
    let (mut both, mut either) = (0.0, 0.0);
    for ((a, t), r) in areas.iter().zip(truth).zip(&mesh.triangle_parts) {
        let (t, r) = (*t == part, *r == part);
        if t && r {
            both += a;
        }
        if t || r {
            either += a;
        }
    }
    if either == 0.0 {
        1.0
    } else {
        both / either
    }
}

/// Strips the labels of procedural instances, runs the rules, compares: the function
/// part and the grasp part must agree (area IoU) on every instance.
#[test]
fn rules_recover_catalogue_labels() {
    const MIN_IOU: f64 = 0.85;
    let mut report = Vec::new();
    let mut worst: Vec<(String, Part, f64)> = Vec::new();
    for category in Category::ALL {
        let mut checked: Vec<Part> = function_parts(category).to_vec();
        checked.extend(grasp_parts(category));
        checked.dedup();
        let mut sums: HashMap<Part, (f64, f64, usize)> = HashMap::new();
        for index in 0..8 {
            let mut mesh = instance(category, index, 11).unwrap();
            let truth = std::mem::replace(
                &mut mesh.triangle_parts,
                vec![Part::Other; mesh.triangles.len()],
            );
            label_parts(&mut mesh).unwrap();
            for &part in &checked {
                if !truth.contains(&part) {
                    continue; // a cup without handle
                }
                let v = iou(&mesh, &truth, part);
                let e = sums.entry(part).or_insert((0.0, 1.0, 0));
                e.0 += v;
                e.1 = e.1.min(v);
                e.2 += 1;
                if v < MIN_IOU {
                    worst.push((mesh.name.clone(), part, v));
                }
            }
        }
        for (part, (sum, min, n)) in sums {
            report.push(format!(
                "{category}/{part:?}: mean IoU {:.3}, min {:.3} over {n}",
                sum / n as f64,
                min
            ));
        }
    }
    report.sort();
    eprintln!("{}", report.join("\n"));
    assert!(worst.is_empty(), "below {MIN_IOU}: {worst:?}");
}

/// A handle fused to the wall (one connected component) is found by the radial
/// test alone. The handle is joined by sharing one vertex with the wall (the closest
/// pair), which moves a few of its triangles by at most that distance.
#[test]
fn rules_find_a_fused_cup_handle() {
    let mut report = Vec::new();
    for index in [0, 1, 2, 4, 5, 6] {
        let mut mesh = instance(Category::Cup, index, 11).unwrap();
        let handle_vertex: Vec<bool> = {
            let mut v = vec![false; mesh.positions.len()];
            for (t, p) in mesh.triangles.iter().zip(&mesh.triangle_parts) {
                if *p == Part::Handle {
                    t.iter().for_each(|&i| v[i as usize] = true);
                }
            }
            v
        };
        let dist = |a: usize, b: usize| {
            let (p, q) = (mesh.positions[a], mesh.positions[b]);
            (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f32>()
        };
        let mut best = (f32::INFINITY, 0, 0);
        for h in (0..mesh.positions.len()).filter(|&i| handle_vertex[i]) {
            for c in (0..mesh.positions.len()).filter(|&i| !handle_vertex[i]) {
                let d = dist(h, c);
                if d < best.0 {
                    best = (d, h, c);
                }
            }
        }
        let (_, h, c) = best;
        for t in &mut mesh.triangles {
            for i in t.iter_mut() {
                if *i as usize == h {
                    *i = c as u32;
                }
            }
        }
        let truth = mesh.triangle_parts.clone();
        label_parts(&mut mesh).unwrap();
        let v = iou(&mesh, &truth, Part::Handle);
        report.push(format!(
            "{}: {v:.3} (joined at {:.1} mm)",
            mesh.name,
            best.0.sqrt() * 1000.0
        ));
        assert!(v >= 0.8, "{}: fused handle IoU {v}", mesh.name);
    }
    eprintln!("fused handle IoU: {}", report.join(", "));
}
