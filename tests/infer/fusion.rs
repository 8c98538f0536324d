//! Fusion and HSR trajectory math with hand-made network outputs.

use glam::{Quat, Vec3};
use mechknow::infer::fusion::{
    fuse, grasp_pose, grasp_pose_with, peak_centroid, plan_axis, FusionConfig, GraspAnchor,
    ObjectRole, PlaceFit, ALIGN_MIN_ELONGATION, CONTACT_CLEARANCE_M, MIN_GRASP_PART_POINTS,
    PEAK_RADIUS_M,
};
use mechknow::infer::trajectory::{
    camera_pose_in_base, hand_waypoints, interpolate, neutral_camera_pose, plan, StepLimits,
    TrajectoryConfig,
};
use mechknow::infer::{
    Function, InferError, NetworkOutput, Pose, BASE_FRAME, CAMERA_FRAME, NUM_CLASSES,
};
use mechknow::vocab::Vocabulary;

const ACTIVATED: f32 = 1.0;
const ASSOCIATED: f32 = 0.0;

/// `n` (even) points symmetric about `center` (their centroid is `center` up to rounding),
/// all with activated flag `flag` and class `label`.
fn cluster(out: &mut NetworkOutput, center: Vec3, n: usize, flag: f32, label: Function) {
    assert!(n.is_multiple_of(2));
    for i in 0..n / 2 {
        let t = i as f32 * 0.37 + 0.1;
        let v = 0.02 * Vec3::new(t.sin(), t.cos(), (2.0 * t).sin());
        for p in [center + v, center - v] {
            out.points.push([p.x, p.y, p.z, flag]);
            out.labels.push(label.class_id());
        }
    }
}

fn empty_output(offsets: [[f32; 7]; 3]) -> NetworkOutput {
    NetworkOutput {
        points: Vec::new(),
        labels: Vec::new(),
        offsets,
    }
}

/// Offsets with distinct positions and non-unit quaternions (`k * unit quaternion`).
fn offsets() -> [[f32; 7]; 3] {
    let q = |axis: Vec3, angle: f32, k: f32| Quat::from_axis_angle(axis.normalize(), angle) * k;
    let o = |p: [f32; 3], q: Quat| [p[0], p[1], p[2], q.x, q.y, q.z, q.w];
    [
        o([0.01, -0.02, 0.03], q(Vec3::Z, 0.3, 2.0)),
        o([0.0, -0.10, 0.05], q(Vec3::new(1.0, 1.0, 0.0), 0.8, 0.5)),
        o([0.02, -0.01, 0.0], q(Vec3::X, -1.2, 3.0)),
    ]
}

fn offset_pose(i: usize) -> (Vec3, Quat) {
    let o = offsets()[i];
    (
        Vec3::new(o[0], o[1], o[2]),
        Quat::from_xyzw(o[3], o[4], o[5], o[6]).normalize(),
    )
}

fn assert_vec_near(a: Vec3, b: Vec3, tol: f32, what: &str) {
    assert!(a.distance(b) <= tol, "{what}: {a:?} vs {b:?}");
}

/// Same rotation (q and -q are the same rotation).
fn assert_quat_near(a: Quat, b: Quat, tol: f32, what: &str) {
    assert!(a.dot(b).abs() >= 1.0 - tol, "{what}: {a:?} vs {b:?}");
}

fn assert_pose_near(a: &Pose, b: &Pose, what: &str) {
    assert_vec_near(a.position, b.position, 1e-5, what);
    assert_quat_near(a.orientation, b.orientation, 1e-6, what);
}

fn expected_state(i: usize, centroid: Vec3) -> Pose {
    let (p, q) = offset_pose(i);
    Pose {
        position: p + centroid,
        orientation: q,
    }
}

fn assert_states(states: &[Pose], centroids: [Vec3; 3]) {
    assert_eq!(states.len(), 3);
    for (i, c) in centroids.into_iter().enumerate() {
        assert_pose_near(
            &states[i],
            &expected_state(i, c),
            &format!("state {}", i + 1),
        );
        assert!((states[i].orientation.length() - 1.0).abs() < 1e-6);
    }
}

/// Hammer (activated, head labelled pound) and apple (associated, all pound).
fn pound_scene() -> (NetworkOutput, Vec3, Vec3) {
    let head = Vec3::new(0.3, -0.1, 1.2);
    let apple = Vec3::new(-0.2, 0.05, 1.0);
    let mut out = empty_output(offsets());
    cluster(&mut out, head, 60, ACTIVATED, Function::Pound);
    cluster(
        &mut out,
        Vec3::new(0.3, 0.1, 1.2),
        200,
        ACTIVATED,
        Function::NoFunction,
    ); // handle
    cluster(&mut out, apple, 80, ASSOCIATED, Function::Pound);
    cluster(&mut out, apple + Vec3::X, 20, ASSOCIATED, Function::Grasp); // distractor
    (out, head, apple)
}

#[test]
fn pound_starts_on_hammer_head_and_rests_on_apple() {
    let (out, head, apple) = pound_scene();
    let f = fuse(&out, &FusionConfig::default()).unwrap();
    assert_eq!(f.function, Function::Pound);
    assert_eq!(f.moving_object, Some(ObjectRole::Activated));
    assert_eq!(
        (
            f.counts.no_function,
            f.counts.grasp,
            f.counts.pound,
            f.counts.pour,
            f.counts.support
        ),
        (200, 20, 140, 0, 0)
    );
    assert_states(&f.states, [head, apple, apple]);
}

#[test]
fn pour_uses_only_the_mouth_parts() {
    let bottle_mouth = Vec3::new(0.1, -0.2, 0.9);
    let cup_mouth = Vec3::new(-0.15, -0.05, 1.1);
    let mut out = empty_output(offsets());
    cluster(&mut out, bottle_mouth, 50, ACTIVATED, Function::Pour);
    cluster(
        &mut out,
        bottle_mouth + Vec3::Y * 0.2,
        300,
        ACTIVATED,
        Function::NoFunction,
    );
    cluster(&mut out, cup_mouth, 70, ASSOCIATED, Function::Pour);
    cluster(
        &mut out,
        cup_mouth + Vec3::Y * 0.1,
        200,
        ASSOCIATED,
        Function::NoFunction,
    );
    // Fewer points of another class on the cup must not shift the pour anchor.
    cluster(
        &mut out,
        cup_mouth + Vec3::Z,
        30,
        ASSOCIATED,
        Function::Pound,
    );
    let f = fuse(&out, &FusionConfig::default()).unwrap();
    assert_eq!(f.function, Function::Pour);
    assert_eq!(f.moving_object, Some(ObjectRole::Activated));
    assert_eq!(f.counts.pour, 120);
    assert_states(&f.states, [bottle_mouth, cup_mouth, cup_mouth]);
}

#[test]
fn support_moves_the_associated_object_onto_the_plate() {
    let plate = Vec3::new(0.0, 0.1, 1.3);
    let cup_bottom = Vec3::new(0.25, 0.0, 1.0);
    let mut out = empty_output(offsets());
    cluster(&mut out, plate, 150, ACTIVATED, Function::Support);
    cluster(
        &mut out,
        plate + Vec3::X * 0.3,
        40,
        ACTIVATED,
        Function::NoFunction,
    );
    cluster(&mut out, cup_bottom, 40, ASSOCIATED, Function::Support);
    cluster(
        &mut out,
        cup_bottom - Vec3::Y * 0.1,
        100,
        ASSOCIATED,
        Function::NoFunction,
    );
    let f = fuse(&out, &FusionConfig::default()).unwrap();
    assert_eq!(f.function, Function::Support);
    assert_eq!(f.moving_object, Some(ObjectRole::Associated));
    assert_states(&f.states, [cup_bottom, plate, plate]);
}

/// A drawer's exposed interior (activated, labelled support: a floor 30 x 10 cm at
/// z = 0.4 and a back wall 15 cm high) and a 16 x 5 x 3 cm case (associated, labelled
/// support) turned 40 degrees, with offsets that lift the case 10 cm above the
/// interior's centroid, tilted 5 degrees.
fn drawer_and_case() -> (NetworkOutput, Vec<Vec3>) {
    let tilt = Quat::from_rotation_x(5f32.to_radians());
    let o = |p: [f32; 3], q: Quat| [p[0], p[1], p[2], q.x, q.y, q.z, q.w];
    let mut out = empty_output([
        o([0.0; 3], Quat::IDENTITY),
        o([0.0, 0.0, 0.2], tilt),
        o([0.0, 0.0, 0.1], Quat::from_rotation_z(0.2) * tilt),
    ]);
    let mut push = |p: Vec3, flag: f32| {
        out.points.push([p.x, p.y, p.z, flag]);
        out.labels.push(Function::Support.class_id());
    };
    for i in 0..31 {
        for j in 0..11 {
            let x = -0.15 + 0.01 * i as f32;
            push(Vec3::new(x, -0.05 + 0.01 * j as f32, 0.4), ACTIVATED);
        }
    }
    for i in 0..11 {
        for k in 2..17 {
            let x = -0.15 + 0.03 * i as f32;
            push(Vec3::new(x, 0.05, 0.4 + 0.01 * k as f32), ACTIVATED);
        }
    }
    let turn = Quat::from_rotation_z(40f32.to_radians());
    let mut case = Vec::new();
    for i in 0..17 {
        for j in 0..5 {
            for z in [0.0, 0.03] {
                let local = Vec3::new(-0.08 + 0.01 * i as f32, -0.025 + 0.0125 * j as f32, z);
                let p = Vec3::new(0.5, 0.3, 0.9) + turn * local;
                push(p, ASSOCIATED);
                case.push(p);
            }
        }
    }
    (out, case)
}

#[test]
fn place_fit_sets_the_case_down_upright_on_the_floor_and_along_the_drawer() {
    let (out, case) = drawer_and_case();
    let fused = |fit| {
        let config = FusionConfig {
            place_fit: fit,
            ..FusionConfig::default()
        };
        let f = fuse(&out, &config).unwrap();
        assert_eq!(f.function, Function::Support);
        f.states
    };
    let carried = |states: &[Pose]| -> Vec<Vec3> {
        let carry = states[2] * states[0].inverse();
        case.iter().map(|p| carry.transform_point(*p)).collect()
    };
    let lowest = |states: &[Pose]| {
        carried(states)
            .iter()
            .map(|p| p.z)
            .fold(f32::INFINITY, f32::min)
    };
    let tilt = |states: &[Pose]| {
        ((states[2].orientation * states[0].orientation.inverse()) * Vec3::Z).angle_between(Vec3::Z)
    };
    let long_axis = |states: &[Pose]| plan_axis(carried(states).into_iter()).unwrap();
    let on_floor = 0.4 + CONTACT_CLEARANCE_M;

    // The regressed states: 10 cm above the interior's centroid, tilted.
    let network = fused(PlaceFit::Network);
    assert!(lowest(&network) - on_floor > 0.05, "{network:?}");
    assert!(tilt(&network) > 4f32.to_radians());
    assert_eq!(fused(PlaceFit::default()), network);

    // Contact: upright, its lowest point the clearance above the floor (not above the
    // wall's points, which spread over many slabs), the lift between S2 and S3 kept.
    let contact = fused(PlaceFit::Contact);
    assert!((lowest(&contact) - on_floor).abs() < 1e-4, "{contact:?}");
    assert!(tilt(&contact) < 1e-3, "{}", tilt(&contact));
    let rise = |s: &[Pose]| s[1].position.z - s[2].position.z;
    assert!((rise(&contact) - rise(&network)).abs() < 1e-4);
    assert_eq!(contact[0], network[0], "S1 stays where the case is");
    // It keeps the network's turn about the vertical: the case is not along the drawer.
    let (angle, elongation) = long_axis(&contact);
    assert!(elongation > ALIGN_MIN_ELONGATION);
    assert!(angle.to_degrees().abs() > 30.0, "{}", angle.to_degrees());

    // Aligned: the same, and the case's long axis along the floor's (x).
    let aligned = fused(PlaceFit::Aligned);
    assert!((lowest(&aligned) - on_floor).abs() < 1e-4);
    assert!(tilt(&aligned) < 1e-3);
    let (angle, _) = long_axis(&aligned);
    assert!(angle.to_degrees().abs() < 1.0, "{}", angle.to_degrees());
    assert!(
        aligned[2].position.distance(contact[2].position) < 1e-5,
        "turned about S3"
    );

    // A round surface gives no long axis to turn to.
    let disk: Vec<Vec3> = (0..200)
        .map(|i| {
            let (r, t) = (0.1 * ((i % 10) as f32 + 1.0) / 10.0, i as f32 * 0.61);
            Vec3::new(r * t.cos(), r * t.sin(), 0.0)
        })
        .collect();
    assert!(plan_axis(disk.into_iter()).unwrap().1 < ALIGN_MIN_ELONGATION);
    assert_eq!("aligned".parse::<PlaceFit>(), Ok(PlaceFit::Aligned));
    assert!("upright".parse::<PlaceFit>().is_err());
}

#[test]
fn grasp_anchored_on_the_part_is_the_grasp_points_centroid() {
    let a = Vec3::new(0.1, 0.0, 1.0);
    let b = Vec3::new(0.3, 0.0, 1.0);
    let mut out = empty_output(offsets());
    cluster(&mut out, a, 100, ACTIVATED, Function::Grasp);
    cluster(&mut out, b, 300, ACTIVATED, Function::NoFunction);
    let part = FusionConfig {
        grasp_anchor: GraspAnchor::Part,
        ..FusionConfig::default()
    };
    let (_, q) = offset_pose(0);
    let f = fuse(&out, &part).unwrap();
    assert_vec_near(f.states[0].position, a, 1e-5, "grasp state on the part");
    assert!(f.states[0].orientation.angle_between(q) < 1e-4);
    let g = grasp_pose_with(&out, &part, &Vocabulary::default()).unwrap();
    assert_vec_near(g.position, a, 1e-5, "grasp pass on the part");
    // The object rule differs by the offset and the non-grasp points.
    let object = grasp_pose(&out).unwrap();
    assert!(object.position.distance(a) > 0.1, "{object:?}");

    // Too few grasp points to be a part: the object rule.
    let mut few = empty_output(offsets());
    cluster(
        &mut few,
        a,
        MIN_GRASP_PART_POINTS - 2,
        ACTIVATED,
        Function::Grasp,
    );
    cluster(&mut few, b, 300, ACTIVATED, Function::NoFunction);
    let g = grasp_pose_with(&few, &part, &Vocabulary::default()).unwrap();
    assert_pose_near(&g, &grasp_pose(&few).unwrap(), "few grasp points");
    assert_eq!("part".parse::<GraspAnchor>(), Ok(GraspAnchor::Part));
    assert!("handle"
        .parse::<GraspAnchor>()
        .unwrap_err()
        .contains("object, part or peak"));
}

/// Grasp labels strewn along the body beside a small dense part pull the part's
/// centroid off it; the peak anchor stays on the dense part, and falls back to the
/// part rule when no ball holds enough labels.
#[test]
fn grasp_anchored_on_the_peak_ignores_labels_strewn_beside_the_part() {
    let handle = Vec3::new(0.1, 0.0, 1.0);
    let mut out = empty_output(offsets());
    let mut grasp = |p: Vec3| {
        out.points.push([p.x, p.y, p.z, ACTIVATED]);
        out.labels.push(Function::Grasp.class_id());
    };
    // 60 labels within 1.2 cm of the handle, and 100 labels 2 mm apart on a line 5-25
    // cm off it: 21 in any ball there.
    for i in 0..60 {
        let t = i as f32 * 0.37;
        grasp(handle + 0.007 * Vec3::new(t.sin(), t.cos(), (2.0 * t).sin()));
    }
    for i in 0..100 {
        grasp(handle + Vec3::X * (0.05 + 0.002 * i as f32));
    }
    cluster(
        &mut out,
        handle + Vec3::Z * 0.2,
        300,
        ACTIVATED,
        Function::NoFunction,
    );
    let with = |anchor| FusionConfig {
        grasp_anchor: anchor,
        ..FusionConfig::default()
    };
    let vocab = Vocabulary::default();
    let part = grasp_pose_with(&out, &with(GraspAnchor::Part), &vocab).unwrap();
    assert!(part.position.distance(handle) > 0.05, "{part:?}");
    let peak = grasp_pose_with(&out, &with(GraspAnchor::Peak), &vocab).unwrap();
    assert!(peak.position.distance(handle) < 0.01, "{peak:?}");
    assert_eq!("peak".parse::<GraspAnchor>(), Ok(GraspAnchor::Peak));

    // The ball's own centroid and count, first of equals.
    let line: Vec<Vec3> = (0..5).map(|i| Vec3::X * (0.015 * i as f32)).collect();
    let (c, n) = peak_centroid(&line).unwrap();
    assert_eq!(n, 3, "{line:?}");
    assert_vec_near(c, line[1], 1e-6, "ball about the second point");
    assert!(peak_centroid(&[]).is_none());

    // Labels no closer than the radius: no ball has enough, so the part rule.
    let mut sparse = empty_output(offsets());
    for i in 0..20 {
        let p = handle + Vec3::X * (1.5 * PEAK_RADIUS_M * i as f32);
        sparse.points.push([p.x, p.y, p.z, ACTIVATED]);
        sparse.labels.push(Function::Grasp.class_id());
    }
    let a = grasp_pose_with(&sparse, &with(GraspAnchor::Peak), &vocab).unwrap();
    let b = grasp_pose_with(&sparse, &with(GraspAnchor::Part), &vocab).unwrap();
    assert_pose_near(&a, &b, "sparse labels");
}

#[test]
fn single_object_is_a_grasp_at_the_object_centroid() {
    let a = Vec3::new(0.1, 0.0, 1.0);
    let b = Vec3::new(0.3, 0.0, 1.0);
    let mut out = empty_output(offsets());
    // 100 grasp points at a, 300 no-function points at b: centroid of all = 0.25a + 0.75b.
    cluster(&mut out, a, 100, ACTIVATED, Function::Grasp);
    cluster(&mut out, b, 300, ACTIVATED, Function::NoFunction);
    let c = 0.25 * a + 0.75 * b;
    let f = fuse(&out, &FusionConfig::default()).unwrap();
    assert_eq!(f.function, Function::Grasp);
    assert_eq!(f.moving_object, Some(ObjectRole::Activated));
    assert_eq!(f.states.len(), 1);
    assert_pose_near(&f.states[0], &expected_state(0, c), "grasp state");
    assert_pose_near(
        &grasp_pose(&out).unwrap(),
        &expected_state(0, c),
        "grasp pass",
    );

    let r = plan(&f, None, &TrajectoryConfig::default()).unwrap();
    assert_eq!(r.camera.hand_waypoints.len(), 1);
    assert_eq!(r.camera.dense_path.len(), 1);
    assert_eq!(r.camera.grasp.as_ref().unwrap().pose, f.states[0]);

    // A lone associated-flag object is a single object too.
    for p in &mut out.points {
        p[3] = ASSOCIATED;
    }
    let f = fuse(&out, &FusionConfig::default()).unwrap();
    assert_eq!(f.function, Function::Grasp);
    assert_eq!(f.moving_object, Some(ObjectRole::Associated));
}

#[test]
fn below_threshold_is_no_function_and_threshold_is_configurable() {
    let build = |n_pound: usize| {
        let mut out = empty_output(offsets());
        cluster(
            &mut out,
            Vec3::new(0.1, 0.0, 1.0),
            n_pound / 2 * 2,
            ACTIVATED,
            Function::Pound,
        );
        if n_pound % 2 == 1 {
            out.points.push([0.1, 0.0, 1.0, ACTIVATED]);
            out.labels.push(Function::Pound.class_id());
        }
        cluster(
            &mut out,
            Vec3::new(0.3, 0.0, 1.0),
            500,
            ACTIVATED,
            Function::NoFunction,
        );
        cluster(
            &mut out,
            Vec3::new(-0.2, 0.0, 1.0),
            500,
            ASSOCIATED,
            Function::NoFunction,
        );
        out
    };
    let default = FusionConfig::default();
    assert_eq!(default.min_function_points, 100);
    let f = fuse(&build(99), &default).unwrap();
    assert_eq!(f.function, Function::NoFunction);
    assert_eq!(f.moving_object, None);
    assert!(f.states.is_empty());
    assert_eq!(f.counts.pound, 99);
    let r = plan(&f, None, &TrajectoryConfig::default()).unwrap();
    assert!(r.camera.dense_path.is_empty() && r.camera.grasp.is_none());

    // Exactly at the threshold the function is reported (its anchor on the associated
    // object is missing here, so recovering the states fails clearly).
    assert!(matches!(
        fuse(&build(100), &default),
        Err(InferError::EmptyFunctionPart {
            function: Function::Pound,
            object: ObjectRole::Associated,
            state: 2
        })
    ));
    let low = FusionConfig {
        min_function_points: 50,
        ..FusionConfig::default()
    };
    assert!(matches!(
        fuse(&build(99), &low),
        Err(InferError::EmptyFunctionPart { .. })
    ));
}

#[test]
fn most_points_wins_among_function_classes() {
    let mut out = empty_output(offsets());
    cluster(
        &mut out,
        Vec3::new(0.0, 0.0, 1.0),
        120,
        ACTIVATED,
        Function::Pour,
    );
    cluster(
        &mut out,
        Vec3::new(0.2, 0.0, 1.0),
        140,
        ACTIVATED,
        Function::Support,
    );
    cluster(
        &mut out,
        Vec3::new(0.4, 0.0, 1.0),
        60,
        ASSOCIATED,
        Function::Support,
    );
    cluster(
        &mut out,
        Vec3::new(0.6, 0.0, 1.0),
        100,
        ASSOCIATED,
        Function::Pour,
    );
    // "no function" has the most points but never wins.
    cluster(
        &mut out,
        Vec3::new(0.8, 0.0, 1.0),
        1000,
        ASSOCIATED,
        Function::NoFunction,
    );
    let f = fuse(&out, &FusionConfig::default()).unwrap();
    // Pour: 120 + 100 = 220 points, support: 140 + 60 = 200.
    assert_eq!(f.function, Function::Pour);
    assert_eq!((f.counts.pour, f.counts.support), (220, 200));
    assert_vec_near(
        f.states[0].position,
        expected_state(0, Vec3::new(0.0, 0.0, 1.0)).position,
        1e-5,
        "S1",
    );
    assert_vec_near(
        f.states[1].position,
        expected_state(1, Vec3::new(0.6, 0.0, 1.0)).position,
        1e-5,
        "S2",
    );
}

/// Angle between two rotations, in f64 for a tight check.
fn angle(a: Quat, b: Quat) -> f64 {
    let (a, b) = (a.as_dquat().normalize(), b.as_dquat().normalize());
    2.0 * a.dot(b).abs().min(1.0).acos()
}

fn sample_waypoints() -> Vec<Pose> {
    let p = |x: f32, y: f32, z: f32, axis: Vec3, ang: f32| Pose {
        position: Vec3::new(x, y, z),
        orientation: Quat::from_axis_angle(axis.normalize(), ang),
    };
    vec![
        p(0.0, 0.0, 1.0, Vec3::Z, 0.0),
        p(0.25, 0.03, 1.0, Vec3::Z, 0.05), // translation-limited
        p(0.25, 0.03, 1.01, Vec3::new(1.0, 2.0, 0.5), 2.5), // rotation-limited
        p(0.25, 0.03, 1.01, Vec3::new(1.0, 2.0, 0.5), 2.5), // repeated waypoint
        p(-0.1, 0.2, 0.8, Vec3::Y, -3.0),  // long way round in q-space: slerp takes the short arc
    ]
}

#[test]
fn interpolation_hits_every_waypoint_and_respects_both_limits() {
    let wps = sample_waypoints();
    for step in [
        StepLimits::default(),
        StepLimits {
            max_translation_m: 0.05,
            max_rotation_rad: 10f32.to_radians(),
        },
    ] {
        let path = interpolate(&wps, &step).unwrap();
        // Every waypoint appears bit-exactly, in order.
        let mut from = 0;
        for (i, w) in wps.iter().enumerate() {
            let k = path[from..]
                .iter()
                .position(|p| p == w)
                .unwrap_or_else(|| panic!("waypoint {i} missing from the path"));
            from += k + 1;
        }
        assert_eq!(path.first(), wps.first());
        assert_eq!(path.last(), wps.last());
        // Both limits hold between consecutive poses.
        for (i, pair) in path.windows(2).enumerate() {
            let d = pair[0].position.distance(pair[1].position);
            let a = angle(pair[0].orientation, pair[1].orientation);
            assert!(
                d <= step.max_translation_m * (1.0 + 1e-4),
                "step {i}: {d} m"
            );
            assert!(
                a <= f64::from(step.max_rotation_rad) * (1.0 + 1e-3),
                "step {i}: {a} rad"
            );
        }
        // And the path is not denser than needed: segments = max of the two requirements.
        let expected: usize = wps
            .windows(2)
            .map(|w| {
                let nt = (f64::from(w[0].position.distance(w[1].position))
                    / f64::from(step.max_translation_m))
                .ceil();
                let nr = (angle(w[0].orientation, w[1].orientation)
                    / f64::from(step.max_rotation_rad))
                .ceil();
                nt.max(nr).max(1.0) as usize
            })
            .sum::<usize>()
            + 1;
        assert!(
            path.len().abs_diff(expected) <= wps.len(),
            "{} poses, expected about {expected}",
            path.len()
        );
    }
    // Default is 1 cm / 2 degrees.
    let d = StepLimits::default();
    assert_eq!(d.max_translation_m, 0.01);
    assert!((d.max_rotation_rad - 2f32.to_radians()).abs() < 1e-9);
}

fn pound_plan() -> (
    mechknow::infer::FusionOutcome,
    Pose,
    mechknow::infer::PlanResult,
) {
    let (out, head, _) = pound_scene();
    let f = fuse(&out, &FusionConfig::default()).unwrap();
    // Hand 12 cm behind the hammer head, approaching along the camera x axis.
    let grasp = Pose::new(
        head + Vec3::new(-0.12, 0.0, 0.02),
        Quat::from_rotation_y(std::f32::consts::FRAC_PI_2) * Quat::from_rotation_z(0.4),
        "grasp",
    )
    .unwrap();
    let r = plan(&f, Some(&grasp), &TrajectoryConfig::default()).unwrap();
    (f, grasp, r)
}

#[test]
fn quaternions_stay_unit_along_the_path() {
    let (_, _, r) = pound_plan();
    assert!(r.camera.dense_path.len() > 10);
    for frame in [&r.camera, &r.base] {
        for p in frame
            .dense_path
            .iter()
            .chain(&frame.hand_waypoints)
            .chain(&frame.object_states)
        {
            let len = p.pose.orientation.length();
            assert!((len - 1.0).abs() < 1e-5, "|q| = {len}");
        }
    }
    let path = interpolate(&sample_waypoints(), &StepLimits::default()).unwrap();
    for p in path {
        assert!((p.orientation.length() - 1.0).abs() < 1e-5);
    }
}

#[test]
fn grasp_to_start_transform_is_applied_consistently() {
    let (f, grasp, r) = pound_plan();
    let hands: Vec<Pose> = r.camera.hand_waypoints.iter().map(|p| p.pose).collect();
    assert_eq!(hands.len(), f.states.len());
    // The hand at S1 is the grasp pose.
    assert_pose_near(&hands[0], &grasp, "H1 = grasp");
    // The hand pose relative to the object is the same in every state.
    let rel0 = f.states[0].inverse() * grasp;
    for (s, h) in f.states.iter().zip(&hands) {
        assert_pose_near(&(s.inverse() * *h), &rel0, "hand in object");
    }
    // Independently: grasp point on the hammer, carried rigidly with the object.
    let grip_in_obj = f.states[0].inverse().transform_point(grasp.position);
    for (s, h) in f.states.iter().zip(&hands) {
        assert_vec_near(
            s.transform_point(grip_in_obj),
            h.position,
            1e-5,
            "grip point",
        );
    }
    assert_eq!(hand_waypoints(&grasp, &f.states), hands);
    assert!(hand_waypoints(&grasp, &[]).is_empty());
}

#[test]
fn camera_to_base_at_neutral_head() {
    let cam = neutral_camera_pose();
    assert_vec_near(
        cam.position,
        Vec3::new(-0.0598, 0.022, 0.9672),
        1e-4,
        "origin",
    );
    assert_vec_near(
        cam.transform_point(Vec3::ZERO),
        cam.position,
        1e-7,
        "origin",
    );
    let dir = |v: Vec3| cam.orientation * v;
    assert_vec_near(dir(Vec3::Z), Vec3::X, 1e-6, "forward");
    assert_vec_near(dir(Vec3::X), Vec3::NEG_Y, 1e-6, "right");
    assert_vec_near(dir(Vec3::Y), Vec3::NEG_Z, 1e-6, "down");
    // A point 1 m in front of the camera is 1 m ahead of it in base_footprint.
    assert_vec_near(
        cam.transform_point(Vec3::new(0.0, 0.0, 1.0)),
        Vec3::new(0.9402, 0.022, 0.9672),
        1e-4,
        "point ahead",
    );
    assert_eq!(camera_pose_in_base(0.0, 0.0, 0.0).unwrap(), cam);
}

#[test]
fn camera_pose_follows_head_joints_and_rejects_out_of_range() {
    let pan = camera_pose_in_base(std::f32::consts::FRAC_PI_2, 0.0, 0.0).unwrap();
    assert_vec_near(pan.orientation * Vec3::Z, Vec3::Y, 1e-6, "pan left");
    // Tilting down (negative) makes the camera look down.
    let tilt = camera_pose_in_base(0.0, -0.5, 0.0).unwrap();
    assert_vec_near(
        tilt.orientation * Vec3::Z,
        Vec3::new(0.5f32.cos(), 0.0, -(0.5f32.sin())),
        1e-6,
        "tilt",
    );
    // The torso rises by half the arm lift.
    let lift = camera_pose_in_base(0.0, 0.0, 0.4).unwrap();
    assert_vec_near(
        lift.position,
        neutral_camera_pose().position + Vec3::Z * 0.2,
        1e-6,
        "lift",
    );
    for (p, t, l) in [
        (2.0, 0.0, 0.0),
        (0.0, 1.0, 0.0),
        (0.0, 0.0, -0.1),
        (f32::NAN, 0.0, 0.0),
    ] {
        assert!(matches!(
            camera_pose_in_base(p, t, l),
            Err(InferError::JointOutOfRange { .. })
        ));
    }
}

#[test]
fn base_frame_poses_are_camera_poses_mapped_by_the_camera_pose() {
    let (out, head, _) = pound_scene();
    let f = fuse(&out, &FusionConfig::default()).unwrap();
    let grasp = Pose::new(head, Quat::IDENTITY, "g").unwrap();
    let camera_in_base = camera_pose_in_base(0.3, -0.4, 0.1).unwrap();
    let cfg = TrajectoryConfig {
        camera_in_base,
        ..TrajectoryConfig::default()
    };
    let r = plan(&f, Some(&grasp), &cfg).unwrap();
    assert_eq!(r.camera.dense_path.len(), r.base.dense_path.len());
    for (c, b) in r.camera.dense_path.iter().zip(&r.base.dense_path) {
        assert_eq!(c.frame, CAMERA_FRAME);
        assert_eq!(b.frame, BASE_FRAME);
        assert_pose_near(&b.pose, &(camera_in_base * c.pose), "base pose");
    }
    assert_eq!(r.camera_in_base.pose, camera_in_base);
}

#[test]
fn result_serialises_to_documented_json() {
    let (_, _, r) = pound_plan();
    let v: serde_json::Value = serde_json::from_str(&r.to_json_pretty().unwrap()).unwrap();
    assert_eq!(v["function"], "pound");
    assert_eq!(v["moving_object"], "activated");
    assert_eq!(v["counts"]["pound"], 140);
    let g = &v["camera"]["grasp"];
    assert_eq!(g["frame"], CAMERA_FRAME);
    assert_eq!(g["position"].as_array().unwrap().len(), 3);
    assert_eq!(v["base"]["dense_path"][0]["frame"], BASE_FRAME);
    assert_eq!(v["camera"]["object_states"].as_array().unwrap().len(), 3);
    // Quaternion order is [x, y, z, w].
    let q = Pose::new(
        Vec3::ZERO,
        Quat::from_rotation_z(std::f32::consts::FRAC_PI_2),
        "q",
    )
    .unwrap();
    let j = serde_json::to_value(q).unwrap();
    let arr: Vec<f64> = serde_json::from_value(j["orientation"].clone()).unwrap();
    assert!(arr[0].abs() < 1e-6 && arr[1].abs() < 1e-6);
    assert!((arr[2] - 0.5f64.sqrt()).abs() < 1e-6 && (arr[3] - 0.5f64.sqrt()).abs() < 1e-6);
    // Round trip, and invalid quaternions are rejected on input.
    let back: mechknow::infer::PlanResult = serde_json::from_value(v).unwrap();
    assert_eq!(back, r);
    let bad = r#"{"position":[0,0,0],"orientation":[0,0,0,0]}"#;
    assert!(serde_json::from_str::<Pose>(bad).is_err());
    assert_eq!(NUM_CLASSES, Function::ALL.len());
    for (i, f) in Function::ALL.iter().enumerate() {
        assert_eq!(Function::from_class_id(i as u8), Some(*f));
    }
    assert_eq!(Function::from_class_id(5), None);
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let cfg = FusionConfig::default();
    let (good, head, _) = pound_scene();

    assert_eq!(
        fuse(&empty_output(offsets()), &cfg),
        Err(InferError::EmptyCloud)
    );
    assert_eq!(
        grasp_pose(&empty_output(offsets())),
        Err(InferError::EmptyCloud)
    );

    let mut nan = good.clone();
    for p in &mut nan.points {
        p[0] = f32::NAN;
    }
    assert!(matches!(
        fuse(&nan, &cfg),
        Err(InferError::NoFinitePoints { .. })
    ));
    assert!(matches!(
        grasp_pose(&nan),
        Err(InferError::NoFinitePoints { .. })
    ));

    let mut some_nan = good.clone();
    some_nan.points[0][3] = f32::INFINITY;
    assert_eq!(fuse(&some_nan, &cfg).unwrap().ignored_points, 1);

    let mut short = good.clone();
    short.labels.pop();
    assert!(matches!(
        fuse(&short, &cfg),
        Err(InferError::LabelCountMismatch { .. })
    ));

    let mut bad_class = good.clone();
    bad_class.labels[3] = 7;
    assert_eq!(
        fuse(&bad_class, &cfg),
        Err(InferError::InvalidClassId { index: 3, id: 7 })
    );

    for (state, q) in [(0usize, [0.0; 4]), (2, [f32::NAN, 0.0, 0.0, 1.0])] {
        let mut bad_q = good.clone();
        bad_q.offsets[state][3..].copy_from_slice(&q);
        assert!(matches!(
            fuse(&bad_q, &cfg),
            Err(InferError::InvalidQuaternion { .. })
        ));
    }
    let mut bad_p = good.clone();
    bad_p.offsets[1][0] = f32::NAN;
    assert!(matches!(
        fuse(&bad_p, &cfg),
        Err(InferError::NonFinitePosition { .. })
    ));
    assert!(Pose::new(Vec3::ZERO, Quat::from_xyzw(0.0, 0.0, 0.0, 0.0), "q").is_err());

    // Pound with no pound points on the hammer: the start anchor is missing (80 pound
    // points remain on the apple, so lower the threshold to keep the pound decision).
    let cfg50 = FusionConfig {
        min_function_points: 50,
        ..FusionConfig::default()
    };
    let mut no_head = good.clone();
    for (p, l) in no_head.points.iter().zip(&mut no_head.labels) {
        if p[3] >= 0.5 && *l == Function::Pound.class_id() {
            *l = Function::NoFunction.class_id();
        }
    }
    assert_eq!(
        fuse(&no_head, &cfg50).map(|f| f.function),
        Err(InferError::EmptyFunctionPart {
            function: Function::Pound,
            object: ObjectRole::Activated,
            state: 1
        })
    );

    let f = fuse(&good, &cfg).unwrap();
    assert_eq!(
        plan(&f, None, &TrajectoryConfig::default()).map(|_| ()),
        Err(InferError::MissingGraspPose {
            function: Function::Pound
        })
    );
    let grasp = Pose::new(head, Quat::IDENTITY, "g").unwrap();
    for step in [
        StepLimits {
            max_translation_m: 0.0,
            ..StepLimits::default()
        },
        StepLimits {
            max_rotation_rad: f32::NAN,
            ..StepLimits::default()
        },
    ] {
        let cfg = TrajectoryConfig {
            step,
            ..TrajectoryConfig::default()
        };
        assert!(matches!(
            plan(&f, Some(&grasp), &cfg),
            Err(InferError::InvalidStep { .. })
        ));
    }
    assert!(interpolate(&[], &StepLimits::default()).unwrap().is_empty());
}
