# Real motion, another frame rate: the Hamner treadmill run at 25 frames/s (knee up to 32 deg/frame)
name: real_shorts_running_25fps
motion: {type: mot, file: motions/opensim_hamner_subject02_running_ik.mot}
garment: {type: shorts}
frames: 100
fps: 25
seed: 302
subject: {model: parametric, height: 1.72}
rig: {radius: 3.6, height: [1.0, 1.6]}
