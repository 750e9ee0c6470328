# Untuned: a tall subject, five cameras on a lower ring, sqlite3 storage
name: tall_shorts_knee_pulling
motion: {type: knee_pulling, speed: 1.15}
garment: {type: shorts, length: 0.24}
frames: 170
fps: 25
seed: 202
subject: {model: parametric, height: 1.92, hip_width: 0.21, waist_girth: 0.90, hip_girth: 1.02,
          thigh_girth: 0.60, knee_girth: 0.41, calf_girth: 0.40, ankle_girth: 0.25,
          foot_length: 0.29}
rig: {cameras: 5, radius: 3.4, height: [0.9, 1.4], azimuth0: 10}
storage: sqlite3
