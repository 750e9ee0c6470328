# Standard suite: skirt, knee bending (squats, knee to ~105 deg, hip flexion to ~100 deg)
name: skirt_knee_bending
motion: {type: knee_bending}
garment: {type: skirt}
frames: 180
fps: 30
seed: 13
subject: {model: parametric, height: 1.68, hip_width: 0.17, waist_girth: 0.72, hip_girth: 0.98}
rig: {radius: 3.5, height: [1.0, 1.6]}
