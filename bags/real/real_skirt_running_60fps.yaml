# Real motion, another frame rate: the Hamner treadmill run in a skirt at 60 frames/s
name: real_skirt_running_60fps
motion: {type: mot, file: motions/opensim_hamner_subject02_running_ik.mot}
garment: {type: skirt}
frames: 150
fps: 60
seed: 303
subject: {model: parametric, height: 1.66, hip_width: 0.17, waist_girth: 0.70, hip_girth: 0.96}
rig: {radius: 3.6, height: [1.0, 1.6]}
