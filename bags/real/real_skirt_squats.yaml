# Real motion: squats from marker-based capture (OpenCap squats1, mocap IK; pelvis tilt to 41 deg)
name: real_skirt_squats
motion: {type: mot, file: motions/opencap_squats1_videoAndMocap.mot}
garment: {type: skirt}
frames: 200
fps: 30
seed: 203
subject: {model: parametric, height: 1.70, hip_width: 0.18, waist_girth: 0.74, hip_girth: 1.00}
rig: {radius: 3.5, height: [1.0, 1.6]}
