//! Vision speed on 640×480 SITL frames (one core): features + histogram + matching against 2,000 templates, for
//! SIFT and ORB; and matching alone (inverted-index query, and query + geometric verification) at 10,000 templates.
//! The frames come from the simulator's `revisit.toml` dive (generated on first use under target/).

use std::path::{Path, PathBuf};
use std::process::Command;

use criterion::{criterion_group, criterion_main, Criterion};
use hippo3d::io::camera::list_frames;
use hippo3d::vision::bow::TemplateStore;
use hippo3d::vision::features::read_image;
use hippo3d::vision::frontend::ViewFrontEnd;
use hippo3d::vision::{Detector, VisionParams};

fn frames() -> Vec<PathBuf> {
    let exe = std::env::current_exe().unwrap();
    let target = exe.parent().and_then(Path::parent).unwrap().to_path_buf();
    let dive = target.join("bench-revisit-dive");
    if !dive.join("frames").exists() {
        let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("sitl/scenarios/revisit.toml");
        let status = Command::new(target.join("hippo3d-sitl"))
            .args(["generate", "--scenario"])
            .arg(scenario)
            .arg("--out")
            .arg(&dive)
            .status()
            .expect("hippo3d-sitl (build the workspace first)");
        assert!(status.success());
    }
    list_frames(&dive.join("frames")).unwrap().into_iter().map(|(_, p)| p).collect()
}

fn bench(c: &mut Criterion) {
    opencv::core::set_num_threads(1).unwrap(); // one core, as the targets are stated
    let frames = frames();
    let images: Vec<_> = frames.iter().map(|p| read_image(p).unwrap()).collect();
    for detector in [Detector::Sift, Detector::Orb] {
        let params = VisionParams { detector, ..Default::default() };
        let mut front = ViewFrontEnd::from_params(&params).unwrap();
        let features: Vec<_> = images.iter().map(|i| front.features(i).unwrap()).collect();
        for k in 0..2000 {
            front.add_template(k as u64, features[k % features.len()].clone());
        }
        let image = &images[40];
        c.bench_function(&format!("{} frame: features + histogram + match (2000 templates)", detector.name()), |b| {
            b.iter(|| {
                let view = front.features(image).unwrap();
                front.match_view(0, view).unwrap()
            })
        });
        c.bench_function(&format!("{} features + histogram", detector.name()), |b| {
            b.iter(|| front.features(image).unwrap())
        });
        // Matching alone at 10,000 templates.
        let mut big = ViewFrontEnd::from_params(&params).unwrap();
        let mut store = TemplateStore::new(1000);
        for k in 0..10_000 {
            big.add_template(k as u64, features[k % features.len()].clone());
            store.insert(k as u64, features[k % features.len()].histogram.clone());
        }
        let query = features[40].clone();
        c.bench_function(&format!("{} match: inverted-index query (10000 templates)", detector.name()), |b| {
            b.iter(|| store.query(&query.histogram, params.candidates))
        });
        c.bench_function(&format!("{} match: query + verification (10000 templates)", detector.name()), |b| {
            b.iter(|| big.match_view(0, query.clone()).unwrap())
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(std::time::Duration::from_secs(4));
    targets = bench
}
criterion_main!(benches);
