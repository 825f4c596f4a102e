# Local hybrid tracker (thesis ch. 4). `video-local` is the same tracker with use_sensors: false.
lht:
  lambda_sensor: 0.5      # λ of Eq. 4.6 (both terms normalised to [0, 1])
  use_sensors: true
  icp_rounds: 5           # correspondence searches per frame (at most; RESULTS.md, session 16)
  lm_iterations: 3        # Levenberg-Marquardt iterations per correspondence set
  samples: 3000           # surface samples of the body model
  per_camera: 80          # occluding-contour points per camera
  max_distance_px: 25.0
  kernel_scale_m: 0.05    # Geman-McClure scale of the point-to-line distances (the final rounds')
  kernel_scale_start_m: 0.15  # the first round's scale, geometric down to kernel_scale_m ...
  kernel_anneal_rounds: 3     # ... over these rounds (graduated non-convexity)
  jacobian: analytic      # the default and faster route; autograd (torch.func) gives the same Jacobian
  damping: 0.001
  pose_tol: 0.001
  seed: 0
  motion_prediction: true    # start each frame from the dynamics' prediction (§5.4.4)
  sensor_prior: 0.05         # then move the joints to the frame's IMU orientations (0 = off) ...
  sensor_fit_iterations: 3
  sensor_fit_min_deg: 5.0    # ... for the sensors more than this off (the others are noise)
