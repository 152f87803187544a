use petrel_core::diffusion::DiffusionModel;
fn main() {
    let m = DiffusionModel::load(std::path::Path::new("assets/models/petrel-2d.json")).unwrap();
    let d = m.layout().len();
    for b in [1usize, 2, 4, 8] {
        let x = vec![0.1f32; b * d];
        let c = vec![0.5f32, 0.0].repeat(b);
        for _ in 0..20 {
            m.predict_eps(&x, 5, &c, b).unwrap();
        }
        let t = std::time::Instant::now();
        for _ in 0..200 {
            m.predict_eps(&x, 5, &c, b).unwrap();
        }
        println!("batch {b}: {:.1} us", t.elapsed().as_secs_f64() * 1e6 / 200.0);
    }
}
