//! Development probe: how one object comes to rest in dropped scenes. For each episode, the
//! top height of every object named NAME (the highest heightmap pixel with its id) and how
//! many pixels of it the camera sees. A lone box-shaped object lies on one of three faces,
//! which its top height tells apart; whether its narrow side then fits the opening decides
//! whether any top-down grasp can lift it.
//!
//! cargo run --release -p symgrasp-sim --example rest_pose -- OBJECTS_DIR NAME EPISODES [SIM_TOML]
use sim::grid::{object_pixels, object_top};
use sim::{BinPickingEnv, GraspEnv, SimConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    let objects = std::path::PathBuf::from(&a[1]);
    let name = &a[2];
    let episodes: u64 = a[3].parse()?;
    let cfg: SimConfig = match a.get(4) {
        Some(p) => toml::from_str(&std::fs::read_to_string(p)?)?,
        None => SimConfig::default(),
    };
    let mut env = BinPickingEnv::new(cfg.with_objects(Some(objects)))?;
    for ep in 0..episodes {
        env.reset(ep)?;
        let ids: Vec<u16> = env.scene().objects.iter().filter(|o| &o.name == name).map(|o| o.id).collect();
        let obs = env.observe();
        for id in ids {
            let top = object_top(&obs.heightmap, &obs.ids, id);
            let seen = object_pixels(&obs.ids, id).len();
            println!("episode {ep} id {id} top_m {top:.4} pixels {seen}");
        }
    }
    Ok(())
}
