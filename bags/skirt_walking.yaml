# Standard suite: skirt, walking (with 3 corrupted cam2 frames, as in the paper's Fig. 7)
name: skirt_walking
motion: {type: walking}
garment: {type: skirt}
frames: 200
fps: 25
seed: 11
subject: {model: parametric, height: 1.68, hip_width: 0.17, waist_girth: 0.72, hip_girth: 0.98}
rig: {radius: 3.5, height: [1.0, 1.6]}
faults:
  corrupt:
    - {camera: cam2, frames: [64, 65, 131]}
