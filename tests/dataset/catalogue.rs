//! Procedural catalogue: every default instance builds, is watertight and valid, has
//! real-world size and its parts; determinism; the unlabelled-mesh rules recover the
//! catalogue's own labels.

use std::collections::HashMap;

use mechknow::data::catalogue::{
    case_kind, catalogue, cup_has_handle, drawer_handle, drawer_opening, food_kind, function_parts,
    grasp_parts, instance, open_instance, CatalogueCounts, HandleKind,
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
            Category::Drawer | Category::Case => {
                panic!("{name}: the default catalogue has no drawers or cases")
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
        if category == Category::Drawer {
            continue; // no part rules: drawer meshes bring their labels
        }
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

fn check_closed_and_centred(mesh: &Mesh) {
    validate_mesh(mesh).unwrap();
    assert!(is_watertight(mesh), "{} is not watertight", mesh.name);
    assert!(
        signed_volume(mesh) > 0.0,
        "{}: normals point inward",
        mesh.name
    );
    let c = surface_centroid(mesh).unwrap();
    assert!(
        c.iter().all(|v| v.abs() < 1e-5),
        "{}: centroid {c:?}",
        mesh.name
    );
}

/// Part of the topmost triangle the vertical line through (x, y) meets, if any.
fn seen_from_above(mesh: &Mesh, x: f64, y: f64) -> Option<Part> {
    let mut best: Option<(f64, Part)> = None;
    for (t, part) in mesh.triangles.iter().zip(&mesh.triangle_parts) {
        let [a, b, c] = t.map(|i| mesh.positions[i as usize].map(f64::from));
        let d = (b[1] - c[1]) * (a[0] - c[0]) + (c[0] - b[0]) * (a[1] - c[1]);
        if d.abs() < 1e-15 {
            continue; // vertical triangle
        }
        let l1 = ((b[1] - c[1]) * (x - c[0]) + (c[0] - b[0]) * (y - c[1])) / d;
        let l2 = ((c[1] - a[1]) * (x - c[0]) + (a[0] - c[0]) * (y - c[1])) / d;
        let l3 = 1.0 - l1 - l2;
        if l1 < 0.0 || l2 < 0.0 || l3 < 0.0 {
            continue;
        }
        let z = l1 * a[2] + l2 * b[2] + l3 * c[2];
        if best.is_none_or(|(bz, _)| z > bz) {
            best = Some((z, *part));
        }
    }
    best.map(|(_, p)| p)
}

/// Bounds of the triangles' corners of `part` (min, max), if it has any.
fn part_bounds(mesh: &Mesh, part: Part) -> Option<([f64; 3], [f64; 3])> {
    let mut out: Option<([f64; 3], [f64; 3])> = None;
    for (t, p) in mesh.triangles.iter().zip(&mesh.triangle_parts) {
        if *p != part {
            continue;
        }
        for &i in t {
            let q = mesh.positions[i as usize].map(f64::from);
            let (lo, hi) = out.get_or_insert((q, q));
            for k in 0..3 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
    }
    out
}

#[test]
fn drawers_build_closed_and_open_with_every_handle() {
    let mut handles = std::collections::HashSet::new();
    for index in 0..6 {
        let closed = instance(Category::Drawer, index, 5).unwrap();
        let open = open_instance(Category::Drawer, index, 5).unwrap();
        assert_eq!(closed.name, format!("drawer_{index:03}"));
        assert_eq!(open.name, format!("drawer_{index:03}_open"));
        let name = &open.name;
        for mesh in [&closed, &open] {
            check_closed_and_centred(mesh);
            assert!(
                (1_000..=20_000).contains(&mesh.triangles.len()),
                "{}: {} triangles",
                mesh.name,
                mesh.triangles.len()
            );
        }
        let closed_areas = part_area(&closed);
        let open_areas = part_area(&open);
        assert!(closed_areas.contains_key(&Part::Handle) && closed_areas.contains_key(&Part::Body));
        assert!(
            !closed_areas.contains_key(&Part::DrawerInterior),
            "{name}: a closed drawer exposes no interior"
        );
        // Sizes: a cabinet 0.36-0.52 m wide, 0.16-0.24 m high; the open one is
        // longer front to back by its opening.
        let [cx, cy, cz] = extents(&closed);
        let [ox, oy, oz] = extents(&open);
        assert!((0.36..=0.52).contains(&cx), "{name}: width {cx}");
        assert!((0.16..=0.24).contains(&cz), "{name}: height {cz}");
        assert!(
            (0.36..=0.52).contains(&cy),
            "{name}: depth {cy} with the handle"
        );
        let opening = drawer_opening(index, 5);
        assert!((0.1..=0.4).contains(&opening), "{name}: opening {opening}");
        assert!(
            ((oy - cy) - opening).abs() < 1e-4,
            "{name}: {oy} - {cy} vs {opening}"
        );
        assert!((ox - cx).abs() < 1e-6 && (oz - cz).abs() < 1e-6, "{name}");
        // The exposed interior: as wide as the drawer, as deep as the opening lets
        // out, seen from above (its floor is the topmost surface at its centre, where
        // the closed drawer shows the cabinet top).
        let interior = open_areas
            .get(&Part::DrawerInterior)
            .copied()
            .unwrap_or(0.0);
        assert!(interior > 0.03, "{name}: interior area {interior}");
        let (lo, hi) = part_bounds(&open, Part::DrawerInterior).unwrap();
        assert!(
            hi[0] - lo[0] > 0.3,
            "{name}: interior width {}",
            hi[0] - lo[0]
        );
        assert!(
            hi[1] - lo[1] > 0.5 * opening,
            "{name}: interior depth {} for opening {opening}",
            hi[1] - lo[1]
        );
        let (mx, my) = (0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]));
        assert_eq!(
            seen_from_above(&open, mx, my),
            Some(Part::DrawerInterior),
            "{name}"
        );
        let (clo, chi) = part_bounds(&closed, Part::Body).unwrap();
        let centre = (0.5 * (clo[0] + chi[0]), 0.5 * (clo[1] + chi[1]));
        assert_eq!(
            seen_from_above(&closed, centre.0, centre.1),
            Some(Part::Body),
            "{name}"
        );
        // The handle variant shows in the geometry: bar and knob stand off the
        // front, a recessed pocket lies behind it.
        let kind = drawer_handle(index);
        handles.insert(kind);
        let (_, handle_hi) = part_bounds(&closed, Part::Handle).unwrap();
        let (_, body_hi) = part_bounds(&closed, Part::Body).unwrap();
        let stand_off = handle_hi[1] - body_hi[1];
        match kind {
            HandleKind::Bar | HandleKind::Knob => {
                assert!(stand_off > 0.015, "{name}: {kind:?} stands off {stand_off}")
            }
            HandleKind::Recessed => {
                assert!(stand_off.abs() < 1e-6, "{name}: pocket reaches {stand_off}")
            }
        }
    }
    assert_eq!(
        handles.len(),
        HandleKind::ALL.len(),
        "every handle variant occurs"
    );
    assert!(open_instance(Category::Cup, 0, 5).is_err());
    assert_ne!(
        instance(Category::Drawer, 0, 5).unwrap().positions,
        instance(Category::Drawer, 3, 5).unwrap().positions
    );
}

#[test]
fn cases_are_elongated_rounded_and_all_body() {
    let mut kinds = std::collections::HashSet::new();
    for index in 0..6 {
        let mesh = instance(Category::Case, index, 5).unwrap();
        check_closed_and_centred(&mesh);
        let name = &mesh.name;
        assert!(part_area(&mesh).keys().all(|p| *p == Part::Body), "{name}");
        let [x, y, z] = extents(&mesh);
        assert!((0.14..=0.23).contains(&x), "{name}: length {x}");
        assert!((0.045..=0.075).contains(&y), "{name}: width {y}");
        assert!((0.03..=0.08).contains(&z), "{name}: height {z}");
        // Rounded ends: the outline narrows towards the tips (a box would not).
        let (_, hi) = bounds(&mesh);
        let near_tip: f64 = mesh
            .positions
            .iter()
            .filter(|p| f64::from(p[0]) > hi[0] - 0.05 * x)
            .map(|p| f64::from(p[1]).abs())
            .fold(0.0, f64::max);
        assert!(
            near_tip < 0.45 * y,
            "{name}: {near_tip} of width {y} near the tip"
        );
        kinds.insert(case_kind(index));
    }
    assert_eq!(kinds.len(), 2, "eyeglass and banana cases both occur");
}

#[test]
fn grasp_and_function_parts_of_the_few_shot_categories() {
    assert_eq!(grasp_parts(Category::Drawer), [Part::Handle]);
    assert_eq!(grasp_parts(Category::Case), [Part::Body]);
    assert_eq!(function_parts(Category::Drawer), [Part::DrawerInterior]);
    // An unlabelled case is all body; a drawer has no rule and says what it needs.
    let mut case = instance(Category::Case, 1, 2).unwrap();
    case.triangle_parts.fill(Part::Other);
    label_parts(&mut case).unwrap();
    assert!(case.triangle_parts.iter().all(|p| *p == Part::Body));
    let mut drawer = instance(Category::Drawer, 1, 2).unwrap();
    let e = label_parts(&mut drawer).unwrap_err().to_string();
    assert!(e.contains("per-vertex 'part' property"), "{e}");
}
