# Standard suite: shorts, knee bending (squats)
name: shorts_knee_bending
motion: {type: knee_bending}
garment: {type: shorts}
frames: 150
fps: 25
seed: 23
subject: {model: parametric, height: 1.78, hip_width: 0.19, waist_girth: 0.82, hip_girth: 0.96,
          thigh_girth: 0.56, knee_girth: 0.39, calf_girth: 0.38, ankle_girth: 0.23,
          foot_length: 0.27}
rig: {radius: 3.5, height: [1.0, 1.6]}
