# Standard suite: skirt, leg crossing with turning (+-40 deg pelvis turns)
name: skirt_leg_crossing
motion: {type: leg_crossing}
garment: {type: skirt}
frames: 220
fps: 25
seed: 12
subject: {model: parametric, height: 1.68, hip_width: 0.17, waist_girth: 0.72, hip_girth: 0.98}
rig: {radius: 3.5, height: [1.0, 1.6]}
