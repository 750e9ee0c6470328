# Standard suite: skirt, walking with the knees pulled up (hip flexion ~85, knee ~100 deg)
name: skirt_knee_pulling
motion: {type: knee_pulling}
garment: {type: skirt}
frames: 160
fps: 25
seed: 14
subject: {model: parametric, height: 1.68, hip_width: 0.17, waist_girth: 0.72, hip_girth: 0.98}
rig: {radius: 3.5, height: [1.0, 1.6]}
