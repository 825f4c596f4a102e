# Local hybrid tracker (thesis ch. 4). `video-local` is the same tracker with use_sensors: false.
lht:
  lambda_sensor: 0.5      # λ of Eq. 4.6 (both terms normalised to [0, 1])
  use_sensors: true
  icp_rounds: 4           # correspondence searches per frame (at most; 4 measured best, RESULTS.md)
  lm_iterations: 3        # Levenberg-Marquardt iterations per correspondence set
  samples: 3000           # surface samples of the body model
  per_camera: 80          # occluding-contour points per camera
  max_distance_px: 25.0
  kernel_scale_m: 0.05    # Geman-McClure scale of the point-to-line distances
  jacobian: analytic      # the default and faster route; autograd (torch.func) gives the same Jacobian
  damping: 0.001
  pose_tol: 0.001
  seed: 0
