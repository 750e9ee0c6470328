# Untuned: the MakeHuman (anny, CC0) body, a wider and higher ring, mixed encodings
name: makehuman_skirt_walking
motion: {type: walking, speed: 0.9, path_radius: 1.2}
garment: {type: skirt, length: 0.5, flare: 1.7}
frames: 180
fps: 30
seed: 101
subject: {model: makehuman}
rig: {radius: 4.2, height: [1.3, 2.0], focal: [600, 660], target_height: 0.6}
render: {encoding: [rgb8, bgr8, rgb8, mono8], exposure: [0.6, 1.4], noise: 3.5}
