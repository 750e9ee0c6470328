# Real motion, other cameras: gait2392 treadmill walk seen by 960x720 cameras (focal 880-960)
name: real_hires_shorts_walking
motion: {type: mot, file: motions/opensim_gait2392_subject01_walk1_ik.mot}
garment: {type: shorts}
frames: 80
fps: 30
seed: 301
subject: {model: parametric, height: 1.74}
rig: {radius: 3.8, height: [1.1, 1.8], width: 960, height_px: 720, focal: [880, 960]}
