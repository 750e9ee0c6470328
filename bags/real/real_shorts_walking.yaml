# Real motion: treadmill walking from marker-based capture (OpenSim gait2392 subject01 walk1 IK)
name: real_shorts_walking
motion: {type: mot, file: motions/opensim_gait2392_subject01_walk1_ik.mot}
garment: {type: shorts}
frames: 110
fps: 30
seed: 201
subject: {model: parametric, height: 1.80, hip_width: 0.19, waist_girth: 0.84, hip_girth: 0.98}
rig: {radius: 3.6, height: [1.1, 1.7]}
