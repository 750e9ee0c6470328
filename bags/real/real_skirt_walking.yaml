# Real motion: overground walking from marker-based capture (OpenCap walking1, mocap IK)
name: real_skirt_walking
motion: {type: mot, file: motions/opencap_walking1_videoAndMocap.mot}
garment: {type: skirt}
frames: 60
fps: 30
seed: 202
subject: {model: parametric, height: 1.66, hip_width: 0.17, waist_girth: 0.70, hip_girth: 0.96}
rig: {radius: 3.5, height: [1.0, 1.6]}
