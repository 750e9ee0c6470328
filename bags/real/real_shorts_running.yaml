# Real motion: treadmill running from marker-based capture (OpenSim Hamner subject02 running IK)
name: real_shorts_running
motion: {type: mot, file: motions/opensim_hamner_subject02_running_ik.mot}
garment: {type: shorts}
frames: 120
fps: 30
seed: 204
subject: {model: parametric, height: 1.76, hip_width: 0.18, waist_girth: 0.80, hip_girth: 0.95}
rig: {radius: 3.6, height: [1.0, 1.6]}
