//! The Foxglove layout shipped in `params/foxglove-layout.json`: every panel of the arrangement is configured,
//! every topic it shows is one the dive log writes, and every plotted field is a field of its message.

use std::collections::BTreeSet;
use std::path::Path;

use hippo3d::io::dive_log::hippo3d_msgs::descriptor_set;
use prost::Message;

fn panels(node: &serde_json::Value, out: &mut Vec<String>) {
    match node {
        serde_json::Value::String(id) => out.push(id.clone()),
        serde_json::Value::Object(split) => {
            panels(&split["first"], out);
            panels(&split["second"], out);
        }
        other => panic!("not a layout node: {other}"),
    }
}

#[test]
fn the_layout_shows_only_what_the_dive_log_writes() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("params/foxglove-layout.json");
    let layout: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    let configs = layout["configById"].as_object().unwrap();
    let mut ids = Vec::new();
    panels(&layout["layout"], &mut ids);
    let kinds: BTreeSet<&str> = ids.iter().map(|id| id.split('!').next().unwrap()).collect();
    assert_eq!(kinds, BTreeSet::from(["3D", "Image", "Plot", "RosOut"]), "{ids:?}");
    for id in &ids {
        assert!(configs.contains_key(id), "{id} has no config");
    }
    let topics: BTreeSet<&str> = hippo3d::io::dive_log::topics().iter().map(|(t, _)| *t).collect();
    let mut shown = Vec::new();
    for (id, config) in configs {
        assert!(ids.contains(id), "{id} is configured but not placed");
        if let Some(t) = config["topics"].as_object() {
            shown.extend(t.keys().cloned());
        }
        if let Some(t) = config["imageMode"]["imageTopic"].as_str() {
            shown.push(t.to_string());
        }
        if let Some(t) = config["topicToRender"].as_str() {
            shown.push(t.to_string());
        }
    }
    for t in ["/hippo3d/experience_map", "/hippo3d/trajectory", "/hippo3d/dead_reckoning", "/camera/image"] {
        assert!(shown.iter().any(|s| s == t), "{t} is not shown");
    }
    for t in &shown {
        assert!(topics.contains(t.as_str()), "{t} is not a dive log topic");
    }
    // The 3D panel draws in `world` and follows the vehicle's frame, both in /tf.
    let three_d = &configs["3D!hippo3d"];
    assert_eq!((three_d["fixedFrame"].as_str(), three_d["followTf"].as_str()), (Some("world"), Some("base_link")));
    // Plots: fields of hippo3d.Status, as its schema names them.
    let set = prost_types::FileDescriptorSet::decode(descriptor_set()).unwrap();
    let status = set.file[0].message_type.iter().find(|m| m.name() == "Status").unwrap();
    let fields: BTreeSet<&str> = status.field.iter().map(|f| f.name()).collect();
    let mut plotted = BTreeSet::new();
    for (id, config) in configs.iter().filter(|(id, _)| id.starts_with("Plot!")) {
        for path in config["paths"].as_array().unwrap() {
            let value = path["value"].as_str().unwrap();
            let (topic, field) = value.split_once('.').unwrap();
            assert_eq!(topic, "/hippo3d/status", "{id}: {value}");
            assert!(fields.contains(field), "{id}: {field} is not a field of hippo3d.Status");
            plotted.insert(field);
        }
    }
    assert!(plotted.contains("position_sigma_m") && plotted.contains("dead_reckoning_difference_m"), "{plotted:?}");
}
