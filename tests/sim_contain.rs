//! Contain success, geometric: the ground-truth goal of the contain rule puts the case
//! in the open drawer, which then closes; shifted 10 cm along the drawer or down it
//! fails (across, a wide drawer still holds it).

use glam::{Quat, Vec3};
use mechknow::data::catalogue::{drawer_opening, instance, open_instance};
use mechknow::data::config::PourApproach;
use mechknow::data::pairs::CONTAIN_PAIR_TYPES;
use mechknow::data::states::{state_poses, ObjectGeometry, PlacedObject, Placement};
use mechknow::data::{Category, LabelledCloud, Mesh, Part};
use mechknow::infer::Pose;
use mechknow::sim::contain::{case_pose_from_state, contain};

const SEED: u64 = 11;

/// The mesh's triangle corners with their triangles' parts: exact part bounds.
fn corners(mesh: &Mesh) -> LabelledCloud {
    let mut c = LabelledCloud::default();
    for (tri, part) in mesh.triangles.iter().zip(&mesh.triangle_parts) {
        for &i in tri {
            c.points.push(mesh.positions[i as usize]);
            c.parts.push(*part);
        }
    }
    c
}

/// The case's mesh pose (in the drawer's frame) at the contain rule's goal state S3,
/// both objects placed as generated in their own frames.
fn goal(drawer: &Mesh, case: &Mesh) -> Pose {
    let (gd, gc) = (
        ObjectGeometry::from_cloud(&corners(drawer)).unwrap(),
        ObjectGeometry::from_cloud(&corners(case)).unwrap(),
    );
    let at_origin = Placement {
        scale: 1.0,
        yaw: 0.0,
        translation: [0.0; 3],
    };
    let placed = |category, geometry| PlacedObject {
        category,
        has_handle: false,
        geometry,
        placement: at_origin,
    };
    let s = state_poses(
        &CONTAIN_PAIR_TYPES[2],
        &[placed(Category::Drawer, &gd), placed(Category::Case, &gc)],
        PourApproach::XSides,
    )
    .unwrap();
    let [x, y, z, qx, qy, qz, qw] = s[2];
    // The state places the case's centroid; its mesh frame follows.
    case_pose_from_state(
        Vec3::new(x, y, z),
        Quat::from_xyzw(qx, qy, qz, qw),
        Vec3::from(gc.whole.centroid),
    )
}

/// The lowest up-facing `DrawerInterior` triangle: the top of the drawer's floor.
fn floor_top(drawer: &Mesh) -> f32 {
    drawer
        .triangles
        .iter()
        .zip(&drawer.triangle_parts)
        .filter(|(_, p)| **p == Part::DrawerInterior)
        .filter_map(|(t, _)| {
            let [a, b, c] = t.map(|i| Vec3::from(drawer.positions[i as usize]));
            ((b - a).cross(c - a).normalize().z > 0.99).then_some(a.z)
        })
        .fold(f32::INFINITY, f32::min)
}

#[test]
fn the_interior_starts_at_the_floor_top() {
    // The rule stands the case on the interior's lowest point, so that point must be
    // the floor's top, not the front's inner face below it (hidden by the floor).
    for d in 0..3 {
        let drawer = open_instance(Category::Drawer, d, SEED).unwrap();
        let gd = ObjectGeometry::from_cloud(&corners(&drawer)).unwrap();
        let lowest = gd.part(Part::DrawerInterior).unwrap().min[2];
        assert!(
            (floor_top(&drawer) - lowest).abs() < 1e-5,
            "{}",
            drawer.name
        );
    }
}

#[test]
fn the_contain_goal_succeeds_and_shifted_it_fails() {
    for (d, c) in [(0, 0), (1, 1), (2, 0)] {
        let drawer = open_instance(Category::Drawer, d, SEED).unwrap();
        let case = instance(Category::Case, c, SEED).unwrap();
        let opening = drawer_opening(d, SEED) as f32;
        let pose = goal(&drawer, &case);
        let verdict = contain(&drawer, opening, &case, &pose).unwrap();
        assert_eq!(verdict, Ok(()), "{} with {}", drawer.name, case.name);

        let shifted = |by: Vec3| Pose {
            position: pose.position + by,
            ..pose
        };
        for (by, kind) in [
            (Vec3::NEG_Y * 0.1, "outside drawer"),
            (Vec3::Y * 0.1, "outside drawer"),
            (Vec3::NEG_Z * 0.1, "outside drawer"),
        ] {
            let v = contain(&drawer, opening, &case, &shifted(by)).unwrap();
            assert_eq!(
                v.as_ref().map_err(|c| c.kind),
                Err(kind),
                "{} shifted by {by}: {v:?}",
                drawer.name
            );
        }
        // Sunk a few millimetres into the floor (below the interior, through the
        // mesh) fails; raised a few millimetres it still rests in the drawer.
        let v = contain(&drawer, opening, &case, &shifted(Vec3::NEG_Z * 0.004)).unwrap();
        let kind = v.map_err(|c| c.kind).unwrap_err();
        assert!(
            ["intersects drawer", "outside drawer"].contains(&kind),
            "{}: {kind}",
            drawer.name
        );
        let v = contain(&drawer, opening, &case, &shifted(Vec3::Z * 0.003)).unwrap();
        assert_eq!(v, Ok(()), "{} raised 3 mm", drawer.name);
        // Pushed back until the case meets the cabinet's back panel (the mesh's
        // lowest y, the panel 8-18 mm thick): the closing check fails.
        let back = drawer
            .positions
            .iter()
            .map(|p| p[1])
            .fold(f32::INFINITY, f32::min);
        let to_back = pose.position.y - (back + 0.006);
        let v = contain(&drawer, to_back, &case, &pose).unwrap();
        assert_eq!(
            v.map_err(|c| c.kind),
            Err("blocks closing"),
            "{}",
            drawer.name
        );
    }
    // A closed drawer has no exposed interior.
    let closed = instance(Category::Drawer, 0, SEED).unwrap();
    let case = instance(Category::Case, 0, SEED).unwrap();
    let e = contain(&closed, 0.2, &case, &Pose::IDENTITY).unwrap_err();
    assert!(e.to_string().contains("no DrawerInterior"), "{e}");
    let drawer = open_instance(Category::Drawer, 0, SEED).unwrap();
    assert!(contain(&drawer, 0.0, &case, &Pose::IDENTITY).is_err());
}
