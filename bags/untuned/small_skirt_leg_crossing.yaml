# Untuned: a small subject, a long skirt, windier, with a dropped and a duplicated image
name: small_skirt_leg_crossing
motion: {type: leg_crossing, speed: 1.2, amplitude: 0.9}
garment: {type: skirt, length: 0.55, flare: 1.45}
frames: 200
fps: 25
seed: 303
subject: {model: parametric, height: 1.55, hip_width: 0.16, waist_girth: 0.66, hip_girth: 0.92,
          thigh_girth: 0.50, knee_girth: 0.34, calf_girth: 0.33, ankle_girth: 0.20,
          foot_length: 0.23}
rig: {radius: 3.8, height: [1.1, 1.7]}
cloth: {wind_speed: 1.4}
faults:
  drop:
    - {camera: cam0, frames: [77]}
  duplicate:
    - {camera: cam3, frames: [120]}
