//! Offscreen renderer: GPU splatting against its CPU twin (pixel-exact), overlays,
//! contact sheets, PNG output, plots and the preview command.

use crate::common;
use glam::Vec3;
use mechknow::commands::preview::{self, PreviewOptions};
use mechknow::data::shard::SceneSet;
use mechknow::data::Function;
use mechknow::render::draw::{self, AXIS_X, AXIS_Y, AXIS_Z};
use mechknow::render::splat::{self, cpu, Cloud, RenderOptions};
use mechknow::render::{
    self, plot, sheet, Camera, RgbaImage, SceneView, ViewDirection, BACKGROUND, OUTLINE,
};

struct Owned {
    xyz: Vec<[f32; 3]>,
    colours: Vec<[u8; 3]>,
    objects: Vec<u32>,
}

impl Owned {
    fn cloud(&self) -> Cloud<'_> {
        Cloud {
            xyz: &self.xyz,
            colours: &self.colours,
            objects: &self.objects,
        }
    }
}

fn random_cloud(n: usize, seed: u64) -> Owned {
    let mut rng = common::Rng::new(seed);
    let mut xyz: Vec<[f32; 3]> = (0..n)
        .map(|_| {
            [
                rng.uniform(-0.3, 0.3),
                rng.uniform(-0.2, 0.2),
                rng.uniform(-0.3, 0.3),
            ]
        })
        .collect();
    // Exact duplicates: equal depths, so the index tie-break decides.
    for i in 0..n / 10 {
        xyz[n - 1 - i] = xyz[i];
    }
    let colours = (0..n)
        .map(|_| {
            [
                rng.next_u32() as u8,
                rng.next_u32() as u8,
                rng.next_u32() as u8,
            ]
        })
        .collect();
    let objects = (0..n).map(|i| u32::from(xyz[i][0] < 0.05)).collect();
    Owned {
        xyz,
        colours,
        objects,
    }
}

/// A camera 1 m in front of the origin looking along +z (OpenCV: image up is -y).
fn front_camera(width: u32, height: u32) -> Camera {
    Camera::look_at(
        Vec3::new(0.0, 0.0, -1.0),
        Vec3::ZERO,
        Vec3::NEG_Y,
        60.0,
        width,
        height,
    )
    .unwrap()
}

fn first_difference(a: &RgbaImage, b: &RgbaImage) -> Option<(u32, u32, [u8; 4], [u8; 4])> {
    assert_eq!(a.dimensions(), b.dimensions());
    a.enumerate_pixels()
        .zip(b.pixels())
        .find(|((_, _, p), q)| p != q)
        .map(|((x, y, p), q)| (x, y, p.0, q.0))
}

fn count_colour(image: &RgbaImage, colour: [u8; 4]) -> usize {
    image.pixels().filter(|p| p.0 == colour).count()
}

#[test]
fn gpu_matches_cpu_pixel_exact() {
    let gpu = common::gpu();
    for (seed, n, radius, (w, h)) in [
        (1, 400, 0, (40, 30)),
        (2, 600, 1, (64, 48)),
        (3, 300, 3, (50, 50)),
        (4, 2000, 2, (96, 64)),
    ] {
        let data = random_cloud(n, seed);
        let camera =
            Camera::frame(data.xyz.iter().copied(), &ViewDirection::default(), w, h).unwrap();
        let opts = RenderOptions::new(w, h, radius);
        let g = splat::render(gpu, &data.cloud(), &camera, &opts).unwrap();
        let c = cpu::render(&data.cloud(), &camera, &opts).unwrap();
        // Tolerance: none (the GPU does integer arithmetic only).
        assert_eq!(
            first_difference(&g, &c),
            None,
            "seed {seed}, radius {radius}"
        );
        let covered = c.pixels().filter(|p| p.0 != BACKGROUND).count();
        assert!(
            covered > (w * h / 10) as usize,
            "seed {seed}: the cloud covers {covered} px only"
        );
    }
}

#[test]
fn nearest_point_wins_and_ties_go_to_the_smallest_index() {
    let gpu = common::gpu();
    let camera = front_camera(9, 9);
    let mut opts = RenderOptions::new(9, 9, 1);
    opts.depth_shading = 0.0;
    // Far point first, near point second: the near one wins wherever both cover.
    let data = Owned {
        xyz: vec![[0.0, 0.0, 0.5], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
        colours: vec![[0, 0, 255], [255, 0, 0], [0, 255, 0]],
        objects: vec![0, 0, 0],
    };
    for image in [
        splat::render(gpu, &data.cloud(), &camera, &opts).unwrap(),
        cpu::render(&data.cloud(), &camera, &opts).unwrap(),
    ] {
        // Points 1 and 2 coincide: index 1 (red) beats index 2 (green); blue is behind both.
        assert_eq!(image.get_pixel(4, 4).0, [255, 0, 0, 255]);
        assert_eq!(
            count_colour(&image, [255, 0, 0, 255]),
            5,
            "a radius-1 disc is 5 px"
        );
        assert_eq!(count_colour(&image, [0, 255, 0, 255]), 0);
        assert_eq!(count_colour(&image, [0, 0, 255, 255]), 0);
    }
    // Without the near points the far one shows.
    let far = Owned {
        xyz: vec![[0.0, 0.0, 0.5]],
        colours: vec![[0, 0, 255]],
        objects: vec![0],
    };
    let image = splat::render(gpu, &far.cloud(), &camera, &opts).unwrap();
    assert_eq!(image.get_pixel(4, 4).0, [0, 0, 255, 255]);
}

#[test]
fn depth_shading_darkens_far_points() {
    let camera = front_camera(21, 9);
    let opts = RenderOptions::new(21, 9, 0);
    let data = Owned {
        xyz: vec![[-0.2, 0.0, 0.0], [0.2, 0.0, 1.0]],
        colours: vec![[200, 200, 200]; 2],
        objects: vec![0, 0],
    };
    let image = cpu::render(&data.cloud(), &camera, &opts).unwrap();
    let lit: Vec<[u8; 4]> = image
        .pixels()
        .filter(|p| p.0 != BACKGROUND)
        .map(|p| p.0)
        .collect();
    assert_eq!(lit.len(), 2);
    let want_far = (200.0f32 * (1.0 - opts.depth_shading)).round() as u8;
    assert!(lit.contains(&[200, 200, 200, 255]), "{lit:?}");
    assert!(
        lit.contains(&[want_far, want_far, want_far, 255]),
        "{lit:?}"
    );
}

#[test]
fn gpu_render_is_deterministic() {
    let gpu = common::gpu();
    let data = random_cloud(1500, 9);
    let camera =
        Camera::frame(data.xyz.iter().copied(), &ViewDirection::default(), 48, 48).unwrap();
    let opts = RenderOptions::new(48, 48, 3);
    let first = splat::render(gpu, &data.cloud(), &camera, &opts).unwrap();
    for _ in 0..3 {
        let again = splat::render(gpu, &data.cloud(), &camera, &opts).unwrap();
        assert_eq!(first_difference(&first, &again), None);
    }
}

/// A square grid of points on the plane z = 0 facing the camera.
fn square(n: usize, half: f32, object: u32, colour: [u8; 3]) -> Owned {
    let mut xyz = Vec::new();
    for i in 0..n {
        for j in 0..n {
            let t = |k: usize| -half + 2.0 * half * k as f32 / (n - 1) as f32;
            xyz.push([t(i), t(j), 0.0]);
        }
    }
    Owned {
        colours: vec![colour; xyz.len()],
        objects: vec![object; xyz.len()],
        xyz,
    }
}

#[test]
fn activated_object_is_outlined() {
    let gpu = common::gpu();
    let camera = front_camera(40, 40);
    let opts = RenderOptions::new(40, 40, 1);
    let mut data = square(30, 0.2, 1, [0, 200, 0]);
    // An associated object next to it (id 0) gets no outline of its own.
    let other = square(10, 0.05, 0, [0, 0, 200]);
    for (p, c) in other.xyz.iter().zip(&other.colours) {
        data.xyz.push([p[0] + 0.4, p[1], p[2]]);
        data.colours.push(*c);
        data.objects.push(0);
    }
    let g = splat::render(gpu, &data.cloud(), &camera, &opts).unwrap();
    let c = cpu::render(&data.cloud(), &camera, &opts).unwrap();
    assert_eq!(first_difference(&g, &c), None);
    let outline = count_colour(&g, OUTLINE);
    assert!(outline >= 40, "outline pixels: {outline}");
    // The centre is inside the square: plain colour, not outline.
    assert_ne!(g.get_pixel(20, 20).0, OUTLINE);
    assert_eq!(&g.get_pixel(20, 20).0[..2], &[0, 200]);
    // Every outline pixel is activated-object territory next to something else:
    // its 4-neighbourhood holds background or the other object's colour.
    for (x, y, p) in g.enumerate_pixels() {
        if p.0 != OUTLINE {
            continue;
        }
        let neighbours = [
            (x.wrapping_sub(1), y),
            (x + 1, y),
            (x, y.wrapping_sub(1)),
            (x, y + 1),
        ];
        assert!(
            neighbours.iter().any(|&(a, b)| a < 40 && b < 40 && {
                let q = g.get_pixel(a, b).0;
                q == BACKGROUND || q[2] > 0
            }),
            "outline pixel ({x}, {y}) is not on the object's edge"
        );
    }
    // The blue object has no outline: no outline pixel lies right of the green square.
    let blue_columns = g
        .enumerate_pixels()
        .filter(|(_, _, p)| p.0[2] > 0 && p.0 != BACKGROUND && p.0 != OUTLINE)
        .map(|(x, _, _)| x)
        .min()
        .expect("blue object visible");
    assert!(g
        .enumerate_pixels()
        .all(|(x, _, p)| p.0 != OUTLINE || x < blue_columns));
}

#[test]
fn axis_markers_are_drawn_at_the_projected_pose() {
    let camera = Camera::frame(
        [[-0.3, -0.3, -0.3], [0.3, 0.3, 0.3]],
        &ViewDirection {
            azimuth_deg: 30.0,
            ..ViewDirection::default()
        },
        80,
        80,
    )
    .unwrap();
    let mut image = RgbaImage::from_pixel(80, 80, image::Rgba(BACKGROUND));
    // Rotation of 90 deg about z: the pose's x axis is world +y, its y axis world -x.
    let q = glam::Quat::from_rotation_z(std::f32::consts::FRAC_PI_2);
    let origin = Vec3::new(0.05, 0.0, 0.0);
    let pose = [origin.x, origin.y, origin.z, q.x, q.y, q.z, q.w];
    draw::axes(&mut image, &camera, &pose, 0.2, 3).unwrap();
    for (direction, colour) in [(Vec3::Y, AXIS_X), (Vec3::NEG_X, AXIS_Y), (Vec3::Z, AXIS_Z)] {
        let (u, v, _) = camera.project(origin + direction * 0.1).unwrap();
        let p = image.get_pixel(u.floor() as u32, v.floor() as u32).0;
        assert_eq!(p, colour, "axis {direction} at ({u}, {v})");
    }
    for colour in [AXIS_X, AXIS_Y, AXIS_Z] {
        assert!(count_colour(&image, colour) > 10);
    }
    // A zero quaternion is an error, not a silent marker.
    let err = draw::axes(&mut image, &camera, &[0.0; 7], 0.2, 1).unwrap_err();
    assert!(err.to_string().contains("quaternion"), "{err}");
}

#[test]
fn segments_behind_the_camera_are_clipped() {
    let camera = front_camera(30, 30);
    let mut image = RgbaImage::from_pixel(30, 30, image::Rgba(BACKGROUND));
    // From behind the camera to in front of it: only the visible part is drawn, no panic.
    draw::segment_3d(
        &mut image,
        &camera,
        Vec3::new(0.0, 0.1, -5.0),
        Vec3::new(0.1, 0.1, 0.0),
        1,
        AXIS_X,
    );
    draw::segment_3d(
        &mut image,
        &camera,
        Vec3::new(0.0, 0.0, -5.0),
        Vec3::new(0.0, 0.0, -3.0),
        1,
        AXIS_Y,
    );
    draw::segment_3d(
        &mut image,
        &camera,
        Vec3::new(-1e3, 0.0, 0.0),
        Vec3::new(1e3, 0.0, 0.0),
        1,
        AXIS_Z,
    );
    assert!(count_colour(&image, AXIS_X) > 0);
    assert_eq!(count_colour(&image, AXIS_Y), 0);
    assert_eq!(
        count_colour(&image, AXIS_Z),
        30,
        "the horizon line crosses the image"
    );
    assert!((0..30).all(|x| image.get_pixel(x, 15).0 == AXIS_Z));
    // Absurd coordinates: no panic, no hang.
    draw::segment_3d(
        &mut image,
        &camera,
        Vec3::new(-1e30, 3.0, 0.0),
        Vec3::new(1e30, -3.0, 1e-30),
        1,
        AXIS_Y,
    );
}

#[test]
fn bad_input_skips_nan_points_and_rejects_bad_sizes() {
    let gpu = common::gpu();
    let camera = front_camera(16, 16);
    let opts = RenderOptions::new(16, 16, 1);
    let good = square(5, 0.1, 1, [0, 200, 0]);
    let mut bad = square(5, 0.1, 1, [0, 200, 0]);
    bad.xyz.push([f32::NAN, 0.0, 0.0]);
    bad.xyz.push([0.0, f32::INFINITY, 0.0]);
    bad.xyz.push([0.0, 0.0, -2.0]); // behind the camera
    bad.colours.extend([[255, 0, 0]; 3]);
    bad.objects.extend([0; 3]);
    // Just outside the image: the disc (radius 1) misses it entirely.
    let (u, _, _) = camera.project(Vec3::new(0.0, 0.0, 0.0)).unwrap();
    let px_per_m = camera.fx / camera.translation.z;
    bad.xyz.push([(16.0 + 1.5 - u) / px_per_m, 0.0, 0.0]);
    bad.colours.push([255, 0, 0]);
    bad.objects.push(0);
    let splats = splat::prepare(&bad.cloud(), &camera, &opts).unwrap();
    assert_eq!(splats.stats.skipped, 4);
    assert_eq!(splats.stats.drawn, 25);
    let with_nan = splat::render(gpu, &bad.cloud(), &camera, &opts).unwrap();
    let without = splat::render(gpu, &good.cloud(), &camera, &opts).unwrap();
    assert_eq!(first_difference(&with_nan, &without), None);

    // Empty cloud: background only, on both paths.
    let empty = Owned {
        xyz: vec![],
        colours: vec![],
        objects: vec![],
    };
    for image in [
        splat::render(gpu, &empty.cloud(), &camera, &opts).unwrap(),
        cpu::render(&empty.cloud(), &camera, &opts).unwrap(),
    ] {
        assert!(image.pixels().all(|p| p.0 == BACKGROUND));
    }

    let zero = RenderOptions::new(0, 16, 1);
    let err = splat::render(gpu, &good.cloud(), &camera, &zero).unwrap_err();
    assert!(err.to_string().contains("image size 0 x 16"), "{err}");
    assert!(cpu::render(&good.cloud(), &camera, &zero).is_err());
    assert!(splat::render(gpu, &good.cloud(), &camera, &RenderOptions::new(16, 16, 99)).is_err());
    let mismatched = Cloud {
        xyz: &good.xyz,
        colours: &good.colours[..3],
        objects: &good.objects,
    };
    let err = splat::render(gpu, &mismatched, &camera, &opts).unwrap_err();
    assert!(err.to_string().contains("3 colours"), "{err}");
    let mut short = splat::prepare(&good.cloud(), &camera, &opts).unwrap();
    short.colours.pop();
    assert!(splat::render_splats(gpu, &short, &opts).is_err());
    assert!(cpu::render_splats(&short, &opts).is_err());
    let mut broken = camera;
    broken.fx = f32::NAN;
    assert!(cpu::render(&good.cloud(), &broken, &opts).is_err());
}

fn scene(seed: u64, n: usize) -> SceneView {
    let mut rng = common::Rng::new(seed);
    let points: Vec<[f32; 4]> = (0..n)
        .map(|i| {
            let activated = i < n / 2;
            let cx = if activated { -0.2 } else { 0.2 };
            [
                cx + rng.uniform(-0.1, 0.1),
                rng.uniform(-0.1, 0.1),
                1.0 + rng.uniform(-0.1, 0.1),
                f32::from(u8::from(activated)),
            ]
        })
        .collect();
    let labels = (0..n).map(|i| (i % 5) as u8).collect();
    let q = [0.0, 0.0, 0.0, 1.0];
    let state = |x: f32| [x, -0.2, 1.0, q[0], q[1], q[2], q[3]];
    SceneView {
        points,
        labels,
        states: Some([state(-0.2), state(0.0), state(0.2)]),
        path: Some(vec![[-0.2, -0.2, 1.0], [0.0, -0.3, 1.0], [0.2, -0.2, 1.0]]),
        number: Some(seed as usize),
    }
}

#[test]
fn contact_sheet_gpu_matches_cpu_and_png_round_trips() {
    let gpu = common::gpu();
    let scenes = [scene(1, 300), scene(2, 200), scene(3, 250)];
    let g = render::contact_sheet(gpu, &scenes, 2, 64).unwrap();
    let c = sheet::cpu::contact_sheet(&scenes, 2, 64).unwrap();
    assert_eq!(first_difference(&g, &c), None);
    // 2 columns x 2 rows of 64 px tiles, 2 px gaps, 16 px legend.
    assert_eq!(g.dimensions(), (2 * 66 + 2, 2 * 66 + 2 + 16));
    for function in Function::ALL {
        let [r, gg, b] = render::function_colour(function);
        assert!(
            g.pixels().any(|p| p.0 == [r, gg, b, 255]),
            "legend swatch of {function:?}"
        );
    }
    assert!(count_colour(&g, OUTLINE) > 0);
    assert!(count_colour(&g, AXIS_X) > 0 && count_colour(&g, AXIS_Z) > 0);

    // A single scene image is the sheet's tile.
    let single = render::scene_image(gpu, &scenes[1], 64).unwrap();
    assert_eq!(
        first_difference(&single, &sheet::cpu::scene_image(&scenes[1], 64).unwrap()),
        None
    );
    let tile = image::imageops::crop_imm(&g, 2 + 66, 2, 64, 64).to_image();
    assert_eq!(first_difference(&single, &tile), None);
    assert!(
        count_colour(&single, sheet::PATH_COLOUR) > 0,
        "the path is drawn"
    );

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sheet.png");
    render::save_png_atomic(&g, &path).unwrap();
    let decoded = image::open(&path).unwrap().to_rgba8();
    assert_eq!(first_difference(&decoded, &g), None);
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(leftovers.len(), 1, "no temp file left: {leftovers:?}");
    let err = render::save_png_atomic(&g, &dir.path().join("missing/sheet.png")).unwrap_err();
    assert!(err.to_string().contains("missing"), "{err}");
}

#[test]
fn contact_sheet_rejects_bad_scenes() {
    let mut bad_label = scene(1, 50);
    bad_label.labels[7] = 9;
    let err = sheet::cpu::contact_sheet(&[scene(2, 50), bad_label], 2, 32).unwrap_err();
    assert!(err.to_string().contains("scene 1, point 7"), "{err}");
    let mut short = scene(1, 50);
    short.labels.pop();
    assert!(sheet::cpu::contact_sheet(&[short], 1, 32).is_err());
    let mut zero_state = scene(1, 50);
    zero_state.states.as_mut().unwrap()[2] = [0.0; 7];
    let err = sheet::cpu::contact_sheet(&[zero_state], 1, 32).unwrap_err();
    assert!(err.to_string().contains("state 2"), "{err}");
    assert!(sheet::cpu::contact_sheet(&[], 1, 32).is_err());
    assert!(sheet::cpu::contact_sheet(&[scene(1, 10)], 0, 32).is_err());
    assert!(sheet::cpu::contact_sheet(&[scene(1, 10)], 1, 0).is_err());
    // An empty scene renders as background (plus its markers), not an error.
    let empty = SceneView::default();
    let image = sheet::cpu::contact_sheet(&[empty], 1, 32).unwrap();
    assert_eq!(image.get_pixel(10, 10).0, BACKGROUND);
}

fn scene_set(scenes: usize, n: usize) -> SceneSet {
    let mut set = SceneSet {
        num_points: n,
        ..SceneSet::default()
    };
    for s in 0..scenes {
        let view = scene(s as u64 + 10, n);
        set.points.extend(view.points.iter().flatten());
        set.labels.extend(&view.labels);
        for pose in view.states.unwrap() {
            set.states.extend(pose);
        }
        set.offsets.extend([0.0; 21]);
        set.function.push((s % 5) as u8);
        set.instances.push(format!("cup_{s:03}+"));
    }
    set
}

#[test]
fn preview_writes_a_contact_sheet_of_the_picked_scenes() {
    let gpu = common::gpu();
    let set = scene_set(7, 120);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("preview.png");
    let options = PreviewOptions {
        count: 4,
        tile: 48,
        ..PreviewOptions::default()
    };
    let report = preview::preview_set(gpu, &set, &out, &options).unwrap();
    assert_eq!(report.scenes, vec![0, 1, 3, 5]);
    let decoded = image::open(&out).unwrap().to_rgba8();
    assert_eq!(decoded.dimensions(), (report.width, report.height));
    assert_eq!(decoded.dimensions(), (2 * 50 + 2, 2 * 50 + 2 + 16));
    // No-function scenes (function 0) get no markers; scene 1 (grasp) does.
    assert!(preview::scene_view(&set, 0).unwrap().states.is_none());
    assert!(preview::scene_view(&set, 1).unwrap().states.is_some());

    let many = PreviewOptions {
        count: 100,
        tile: 16,
        ..PreviewOptions::default()
    };
    assert_eq!(
        preview::preview_set(gpu, &set, &out, &many).unwrap().scenes,
        (0..7).collect::<Vec<_>>()
    );
    let zero = PreviewOptions {
        count: 0,
        ..PreviewOptions::default()
    };
    assert!(preview::preview_set(gpu, &set, &out, &zero).is_err());
    assert!(preview::preview_set(gpu, &SceneSet::default(), &out, &options).is_err());
    let mut broken = set.clone();
    broken.labels.pop();
    assert!(preview::scene_view(&broken, 6).is_err());
}

#[test]
fn seeded_scene_picks_are_distinct_sorted_and_reproducible() {
    let a = preview::pick_scenes(100, 10, Some(5));
    assert_eq!(a, preview::pick_scenes(100, 10, Some(5)));
    assert_ne!(a, preview::pick_scenes(100, 10, Some(6)));
    assert!(a.windows(2).all(|w| w[0] < w[1]) && a.iter().all(|&i| i < 100));
    assert_eq!(preview::pick_scenes(10, 5, None), vec![0, 2, 4, 6, 8]);
    assert_eq!(preview::pick_scenes(3, 5, Some(1)), vec![0, 1, 2]);
}

#[test]
fn preview_cli_reports_a_missing_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_mechknow"))
        .arg("preview")
        .arg(dir.path().join("nothing"))
        .arg("--out")
        .arg(dir.path().join("p.png"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("adapter: ") && stderr.contains("nothing"),
        "{stderr}"
    );
    assert!(!dir.path().join("p.png").exists());
}

#[test]
fn line_plot_puts_a_constant_series_on_its_row() {
    let (w, h) = (200, 120);
    let ramp: Vec<(f64, f64)> = (0..=10).map(|i| (i as f64, i as f64 / 10.0)).collect();
    let flat: Vec<(f64, f64)> = (0..=10).map(|i| (i as f64, 0.25)).collect();
    let image = plot::line_plot(&[("ramp".into(), ramp), ("flat".into(), flat)], w, h).unwrap();
    let (left, top, pw, ph) = plot::plot_area(w, h);
    let row = top + ((1.0 - 0.25) * (ph - 1) as f64).round() as u32;
    let colour = plot::SERIES_COLOURS[1];
    for x in left..left + pw {
        assert_eq!(
            image.get_pixel(x, row).0,
            colour,
            "flat series at ({x}, {row})"
        );
    }
    let rows: std::collections::BTreeSet<u32> = image
        .enumerate_pixels()
        .filter(|(x, y, p)| p.0 == colour && *y > top && *x >= left)
        .map(|(_, y, _)| y)
        .collect();
    assert_eq!(
        rows.into_iter().collect::<Vec<_>>(),
        vec![row],
        "only the legend swatch elsewhere"
    );
    // The ramp runs from the bottom-left to the top-right corner of the area.
    let ramp_colour = plot::SERIES_COLOURS[0];
    assert_eq!(image.get_pixel(left, top + ph - 1).0, ramp_colour);
    assert_eq!(image.get_pixel(left + pw - 1, top).0, ramp_colour);
}

#[test]
fn lines_between_integer_points_have_no_gaps() {
    let mut image = RgbaImage::from_pixel(300, 300, image::Rgba(BACKGROUND));
    for k in 0..300 {
        draw::line_2d(&mut image, (0.0, k as f32), (299.0, k as f32), 1, AXIS_X);
    }
    assert_eq!(count_colour(&image, AXIS_X), 300 * 300);
    let mut image = RgbaImage::from_pixel(300, 300, image::Rgba(BACKGROUND));
    draw::line_2d(&mut image, (0.0, 0.0), (299.0, 299.0), 1, AXIS_Y);
    assert!((0..300).all(|i| image.get_pixel(i, i).0 == AXIS_Y));
}

#[test]
fn plots_survive_empty_and_nan_series() {
    let nan = vec![(0.0, f64::NAN), (1.0, f64::INFINITY), (f64::NAN, 2.0)];
    for series in [
        vec![],
        vec![("empty".to_string(), vec![])],
        vec![("nan".to_string(), nan.clone())],
    ] {
        let image = plot::line_plot(&series, 100, 80).unwrap();
        assert_eq!(image.dimensions(), (100, 80));
    }
    let broken = vec![(0.0, 1.0), (1.0, f64::NAN), (2.0, 3.0), (3.0, 3.0)];
    plot::line_plot(
        &[("gap".into(), broken), ("single".into(), vec![(1.0, 1.0)])],
        100,
        80,
    )
    .unwrap();
    assert!(plot::line_plot(&[], 0, 80).is_err());
    plot::line_plot(&[("tiny".into(), vec![(0.0, 0.0), (1.0, 1.0)])], 3, 3).unwrap();

    let log: Vec<plot::EpochMetrics> = (0..5)
        .map(|e| plot::EpochMetrics {
            epoch: e as f64,
            train_loss: 1.0 / (e as f64 + 1.0),
            val_loss: if e == 2 {
                f64::NAN
            } else {
                1.2 / (e as f64 + 1.0)
            },
            point_accuracy: 0.5 + 0.1 * e as f64,
            function_accuracy: 0.6,
            position_mae: f64::NAN,
        })
        .collect();
    let figure = plot::training_curves(&log, 160, 100).unwrap();
    assert_eq!(figure.dimensions(), (320, 200));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("curves.png");
    plot::save_png_atomic(&figure, &path).unwrap();
    assert_eq!(
        image::open(&path).unwrap().to_rgba8().dimensions(),
        (320, 200)
    );
}
