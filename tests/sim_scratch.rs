use mechknow::sim::trials::*;
use mechknow::sim::tasks::*;
use mechknow::data::shard::Split;
use mechknow::sim::*;
use rapier3d::parry::query;

#[test]
fn scratch() {
    let d = load(std::path::Path::new("/tmp/succ/data"), Split::Test).unwrap();
    let mut ms = MeshSource::new(d.config.clone());
    for index in [128usize, 82, 223] {
        let pair = mechknow::data::pairs::PairType::from_id(d.pair_types[index]).unwrap();
        let scene = ms.scene(pair, &d.sources[index], &d.set.instances[index]).unwrap();
        let (f, role, states, grasp) = truth_plan(&d.set, index, &scene).unwrap();
        let plan = plan_path(f, role, states.clone(), grasp, None).unwrap();
        let path = HandPath::new(&plan.path).unwrap();
        let h = &scene.objects[0];
        let t = &scene.objects[1];
        let end = path.carried(path.duration(), &h.rest_pose());
        let pe = mechknow::sim::world::to_engine(&end);
        let pt = mechknow::sim::world::to_engine(&t.rest_pose());
        let dist = query::distance(&pe, h.shape.as_ref(), &pt, t.shape.as_ref()).unwrap();
        let head = h.part_bounds(mechknow::data::Part::Head).unwrap();
        println!("{index} {} states {:?} grasp {:?} dist {dist:?} target max {:?} head bounds {:?} end {:?} path {}", d.set.instances[index], states.iter().map(|s| s.position).collect::<Vec<_>>(), grasp.position, t.max, head, end.position, plan.path.len());
    }
}

#[test]
fn scratch2() {
    use rapier3d::prelude::*;
    let d = load(std::path::Path::new("/tmp/succ/data"), Split::Test).unwrap();
    let mut ms = MeshSource::new(d.config.clone());
    let index = 223usize;
    let pair = mechknow::data::pairs::PairType::from_id(d.pair_types[index]).unwrap();
    let scene = ms.scene(pair, &d.sources[index], &d.set.instances[index]).unwrap();
    let (f, role, states, grasp) = truth_plan(&d.set, index, &scene).unwrap();
    let plan = plan_path(f, role, states.clone(), grasp, None).unwrap();
    let path = HandPath::new(&plan.path).unwrap();
    let h = &scene.objects[0];
    let t = &scene.objects[1];
    let end = path.carried(path.duration(), &h.rest_pose());
    let mut world = PhysicsWorld::new();
    let all = ActiveCollisionTypes::all();
    let tc = mechknow::sim::world::insert_fixed(&mut world, t, t.trimesh_collider(t.triangles.clone()).unwrap().active_collision_types(all));
    let (hb, hc) = world.insert(RigidBodyBuilder::kinematic_position_based().pose(mechknow::sim::world::to_engine(&end)), h.trimesh_collider(h.triangles.clone()).unwrap().active_collision_types(all));
    for _ in 0..3 { world.bodies.get_mut(hb).unwrap().set_next_kinematic_position(mechknow::sim::world::to_engine(&end)); world.step(); }
    println!("pairs {}", world.narrow_phase.contact_pairs().count());
    if let Some(p) = world.narrow_phase.contact_pair(hc, tc) {
        println!("manifolds {}", p.manifolds().len());
        for m in p.manifolds() { for q in &m.points { println!("dist {}", q.dist); } }
    } else { println!("no pair"); }
    // ball test
    let (_bb, bc) = world.insert(RigidBodyBuilder::dynamic().translation(end.position), ColliderBuilder::ball(0.01));
    world.step();
    println!("ball pair {:?}", world.narrow_phase.contact_pair(bc, hc).map(|p| p.manifolds().len()));
}

#[test]
fn scratch3() {
    let d = load(std::path::Path::new("/tmp/succ/data"), Split::Test).unwrap();
    let mut ms = MeshSource::new(d.config.clone());
    let index = 223usize;
    let pair = mechknow::data::pairs::PairType::from_id(d.pair_types[index]).unwrap();
    let scene = ms.scene(pair, &d.sources[index], &d.set.instances[index]).unwrap();
    let (f, role, states, grasp) = truth_plan(&d.set, index, &scene).unwrap();
    let plan = plan_path(f, role, states.clone(), grasp, None).unwrap();
    let path = HandPath::new(&plan.path).unwrap();
    println!("dur {} start {:?} end {:?}", path.duration(), path.start(), path.end());
    println!("carried end {:?}", path.carried(path.duration(), &scene.objects[0].rest_pose()));
    println!("{:?}", pound(&scene.objects[0], &scene.objects[1], &path));
}

#[test]
fn scratch4() {
    use rapier3d::prelude::*;
    let d = load(std::path::Path::new("/tmp/succ/data"), Split::Test).unwrap();
    let mut ms = MeshSource::new(d.config.clone());
    let index = 223usize;
    let pair = mechknow::data::pairs::PairType::from_id(d.pair_types[index]).unwrap();
    let scene = ms.scene(pair, &d.sources[index], &d.set.instances[index]).unwrap();
    let (f, role, states, grasp) = truth_plan(&d.set, index, &scene).unwrap();
    let plan = plan_path(f, role, states.clone(), grasp, None).unwrap();
    let path = HandPath::new(&plan.path).unwrap();
    let h = &scene.objects[0];
    let t = &scene.objects[1];
    let rest = h.rest_pose();
    let mut world = PhysicsWorld::new();
    world.integration_parameters.dt = 1.0/240.0;
    let all = ActiveCollisionTypes::all();
    let tc = mechknow::sim::world::insert_fixed(&mut world, t, t.trimesh_collider(t.triangles.clone()).unwrap().active_collision_types(all));
    let (hb, hc) = world.insert(RigidBodyBuilder::kinematic_position_based().translation(h.origin), h.trimesh_collider(h.triangles.clone()).unwrap().active_collision_types(all));
    let steps = (path.duration() / (1.0/240.0)).ceil() as usize + 1;
    for step in 0..=steps {
        let tt = (step as f32 / 240.0).min(path.duration());
        world.bodies.get_mut(hb).unwrap().set_next_kinematic_position(mechknow::sim::world::to_engine(&path.carried(tt, &rest)));
        world.step();
        let n = world.narrow_phase.contact_pair(hc, tc).map(|p| p.manifolds().iter().flat_map(|m| m.points.iter().map(|q| q.dist)).fold(f32::MAX, f32::min));
        if step % 50 == 0 || step + 3 > steps { println!("{step} {:?} {:?}", world.bodies[hb].translation(), n); }
    }
}

#[test]
fn scratch5() {
    let d = load(std::path::Path::new("/tmp/succ/data"), Split::Test).unwrap();
    let mut ms = MeshSource::new(d.config.clone());
    let (_, scenes) = draw_scenes(&d.set, Task::Pour, 3, 0);
    for index in scenes {
        let pair = mechknow::data::pairs::PairType::from_id(d.pair_types[index]).unwrap();
        let scene = ms.scene(pair, &d.sources[index], &d.set.instances[index]).unwrap();
        let (f, role, states, grasp) = truth_plan(&d.set, index, &scene).unwrap();
        let plan = plan_path(f, role, states.clone(), grasp, None).unwrap();
        let path = HandPath::new(&plan.path).unwrap();
        let t0 = std::time::Instant::now();
        let start = particle_start(&scene.objects[0]);
        println!("{} fill {} in {:?}; tris {} {}; duration {}", d.set.instances[index], start.len(), t0.elapsed(), scene.objects[0].triangles.len(), scene.objects[1].triangles.len(), path.duration());
        let t0 = std::time::Instant::now();
        let r = pour(&scene.objects[0], &scene.objects[1], &path);
        println!("{:?} in {:?}", r, t0.elapsed());
    }
}
