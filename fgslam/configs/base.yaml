# fgslam base configuration. Dataset configs override this file; CLI key=value overrides both.
# Every key that may be set must appear here: unknown keys are an error (but for a graph plug-in's own
# graph.<name> keys, which its settings class declares: README "Extending the graph").
seed: 0
device: cpu            # cpu | cuda
out: null              # run directory; default runs/<dataset>-<time>

data:
  kind: null           # null: detect from the layout | tum | replica | scannet | folder | synthetic | kitti | euroc
                       # | rosbag (a ROS 1 .bag, a ROS 2 bag folder or its .db3 / .mcap)
  path: null
  frames: null         # "A:B[:S]" selection (quote it: YAML reads 10:20 as a base-60 number)
  size: [320, 240]     # [W, H] after resize + centre crop; null keeps the native size
  pixels: null         # a pixel budget instead of size: the native aspect ratio at about this many pixels (76800:
                       # 320x240 at 4:3, 370x208 at 16:9); null: size applies
  intrinsics: null     # [fx, fy, cx, cy] of the native image (folder datasets, or to override) | auto: the focal length
                       # estimated from the opening frames' flow, principal point at the centre, no distortion
                       # (fgslam/tracking/self_calibration.py); a folder or video without camera.yaml and without this is auto
  distortion: null     # [k1, k2, p1, p2, k3] (camera_model pinhole) | [k1, k2, k3, k4] (fisheye); null: the
                       # dataset's own (camera.yaml, its calibration file, the TUM table) or none
  camera_model: pinhole  # the lens model of data.distortion: pinhole (OpenCV's radial-tangential) | fisheye
                       # (Kannala-Brandt, cv2.fisheye); frames are undistorted to a pinhole that sees valid input everywhere
  camera_file: null    # a calibration in place of the dataset's own (data.intrinsics / data.distortion still override
                       # it): a COLMAP cameras.txt (PINHOLE, SIMPLE_PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV,
                       # OPENCV_FISHEYE; one camera) | a Kalibr camchain .yaml (cam0: pinhole, radtan | equidistant)
                       # | a camera.yaml
  depth_scale: null    # GT depth PNG scale; null: the dataset's default
  groundtruth: null    # folder datasets: TUM trajectory of GT poses T_wc, timestamps the frames' (frame numbers for images);
                       # kitti: a KITTI poses file (default: poses/NN.txt beside the sequences folder)
  camera: null         # euroc: cam0 | cam1 (null: cam0)
  topic: null          # rosbag: the image topic (sensor_msgs/Image mono8 | rgb8 | bgr8, or CompressedImage); null: the
                       # bag's only one
  camera_info_topic: null # rosbag: the CameraInfo topic of the intrinsics; null: camera_info beside the image topic
  rolling_shutter: 0.0 # readout time (s) from the first sensor row to the last; > 0 rectifies every frame to the
                       # global-shutter image of its timestamp (that of the middle row), angular velocities from the
                       # DIS flow between consecutive frames or the given poses (fgslam/data/rolling_shutter.py)

tracking:
  refine_intrinsics: false  # given intrinsics: refine their focal length from the opening frames' flow as `auto` does
                            # (off: on TUM fr1/rpy it moves the calibration +2%, ATE 1.19 -> 1.37 cm; docs/RESULTS.md)
  source: slam         # slam | gt (dataset GT poses) | file (trajectory_file): gt/file hold every pose at the
                       # given one (keyframe depths from flow, no backend, no scale normalisation: outputs keep its units)
  trajectory_file: null   # source=file: TUM trajectory 'timestamp tx ty tz qx qy qz qw' (T_wc), e.g. COLMAP's or a trajectory.txt
  trajectory_max_diff: 0.02  # source=file: seconds; a frame takes the pose interpolated / nearest within this
  flow: dis            # dis | spynet | raft
  weights: null        # flow weights (spynet folder, raft .pth); null: ../shared/weights or torch cache
  flow_preset: fine    # dis: ultrafast | fast | medium | fine (patches at full resolution, no variational
                       # refinement: the grid's block mean averages instead; fgslam/flow/dis.py says why)
  flow_levels: null    # spynet: pyramid levels to run, coarsest first (1-6); null: all the image supports
  flow_model: small    # raft: small | large
  allow_download: false  # raft: let torchvision fetch its default weights into the torch hub cache (else cache only)
  flow_iters: 12       # raft: recurrent update iterations
  flow_fb_check: true  # confidence from forward-backward consistency too (a second flow pass)
  stride: 8            # grid stride of the tracker's inverse depths
  flow_border: 8       # flow whose source or target is this close (image px) to the border gets no weight (DIS under-estimates it)
  motion_threshold: 1.0   # mean flow on the grid (grid pixels) that makes a keyframe (synthetic: 2.0 -> 1.3 cm ATE, 1.0 -> 1.0 cm)
  warmup: 8            # keyframes optimised together (keyframe 0 held) before the sliding window starts
  warmup_init: flow    # how warm-up keyframes are placed: flow (motion-only on the current depths, 1 before any is
                       # estimated) | essential (five-point essential matrix + triangulation: forward motion, where
                       # constant depths read a forward step as a sideways one; fgslam/tracking/two_view.py)
                       # | auto (essential where the two-view motion runs within 26 deg of the optical axis, else flow:
                       # own footage that drives, walks or turns; fgslam/tracking/tracker.py is_forward_step)
  window: 10
  mode: dspo           # dba | dspo | joint (dspo/joint need a mono prior; without one they run dba)
  min_confidence: 0.2  # mean flow confidence under which a frame cannot become a keyframe (black, blurred)
  keyframe_before_loss: false  # a frame under min_confidence makes the previous (trackable) frame a keyframe and is
                               # measured again from it: motion that outruns the flow before crossing the threshold
  radius: 2            # temporal edges to this many previous keyframes, both directions
  proximity_max_flow: 12.0  # proximity edge only if the predicted mean grid flow is below this (grid px)
  proximity_nms: 2     # a chosen proximity keyframe suppresses its neighbours within this many ids
  max_proximity_edges: 2    # proximity picks per new keyframe (each gives two directed edges)
  parallax_edges: 0    # picks per new keyframe of the older keyframes with the most predicted parallax
                       # (graph.parallax_pairs); off: on TUM fr1/rpy 1 pick costs `run --tracking-only` 0.3 cm
  refine_rounds: 2     # geometry-initialised flow + optimisation rounds per new keyframe
  warmup_rounds: 3     # the same for the warm-up initialisation
  iterations: 6        # Levenberg-Marquardt iterations per window stage
  warmup_iterations: 15
  dspo_rounds: 1       # stage 1 / stage 2 alternations per round (mode dspo)
  fixed_keyframes: 2   # oldest window keyframes held (gauge: pose and scale)
  depth_anchor: 0.0    # prior weight holding the depths of held keyframes with edges into the window (0: off;
                       # fgslam/tracking/window.py); 1.0 helps the frontend alone, not the pipeline whose BA re-solves depths
  depth_damping: 0.1   # prior weight at the depths each window keyframe (but depth_anchor's) enters a stage with (0: off;
                       # none in the warm-up): with too little parallax the flow lets translations and depths shrink together.
                       # TUM fr1/rpy, five offsets: frontend alone 2.12-2.47 cm against 2.13-3.57 at 0; with the backend
                       # 1.63-2.21 (mean 1.80) against 1.52-2.23 (1.84); synthetic room unchanged (docs/RESULTS.md)
  posed_depth_prior: 2.0   # source gt/file: weak prior at each keyframe's current depths (fgslam/tracking/posed.py)
  robust: 0.5          # Huber threshold of the weighted flow residual (grid px)
  alpha1: 0.01         # mono prior weight on high-error (multi-view inconsistent) pixels
  alpha2: 1.0          # mono prior weight on low-error pixels
  consistency_eta: 0.01     # multi-view agreement threshold, fraction of the mean depth
  consistency_min: 2   # neighbours that must agree for a low-error pixel
  consistency_neighbours: [-1, -2, -3, 1, 2, 3]
  min_valid_fraction: 0.2   # an update leaving fewer constrained pixels in a keyframe is rejected
  max_cost_ratio: 10.0      # an update multiplying the cost by more than this is rejected
  nonkeyframes: smooth # smooth (trajectory.txt from one graph over all frames: each frame's pose a prior, keyframes and
                       # refined non-keyframes alike, a constant-velocity prior between consecutive frames; noise from the
                       # poses themselves, fgslam/tracking/smoothing.py) | refine (motion-only against the previous
                       # keyframe, one frame at a time) | interpolate (between the keyframes around it)

mono:
  kind: none           # none | pydnet | dpt | depth_anything | files | simulated
  weights: null        # pydnet: .tflite (null: ../shared/weights/pydnet); dpt/depth_anything: dir or hub id
  path: null           # folder for kind=files
  cache: true          # keep each frame's prior in <run>/mono_priors/NNNNN.npy
  allow_download: false  # dpt/depth_anything: let transformers fetch a hub id (else local cache only)
  output: null         # depth | disparity; null: the backend's own (files: depth; dpt/depth_anything: disparity)
  metric: false        # files: the values are metres
  png_scale: 1.0       # files: 16-bit PNG values are divided by this
  simulated:           # SIMULATED prior from GT depth (benchmarks only); see fgslam/priors/simulated.py
    seed: 0
    scale_range: [0.2, 5.0]     # global inverse-depth scale, log-uniform
    max_shift: 0.3              # global inverse-depth shift, up to this x median
    warp: 0.08                  # low-frequency log warp std
    warp_cells: 3
    noise: 0.03                 # per-pixel log noise std
    edge_blur: 0.005            # blur sigma, fraction of image width
    planes: 2                   # wrong planar regions per frame
    plane_size: [0.06, 0.15]    # their semi-axes, fraction of image width
    plane_error: 0.3            # their inverse-depth error, up to this fraction
    absrel_target: [0.04, 0.12] # abs-rel after alignment the defaults aim at (tested)

fusion:
  mode: confidence     # confidence | splatslam | mv | mono
  weights: agreement   # confidence's w_mv: linear (the paper's n / N_key) | calibrated (inverse-variance per count)
                       # | agreement (count and the pixel's disagreement with the prior; fgslam/fusion/fuse.py)
  prior_align: local   # prior for every mode: global (DSPO's theta, gamma) | local (+ smooth scale field fitted
                       # to multi-view depth with n >= 2, fgslam/fusion/align.py)
  mono_stability: false  # confidence: scale the prior's weight by its temporal stability (the fraction of neighbours
                         # whose aligned prior agrees at the pixel; fgslam/fusion/fuse.py prior_stability), then renormalise
  eta: 0.01
  neighbours: [-1, -2, -3, 3, 4, 5]

mapping:
  enabled: true
  backend: cpu         # torch | cpu | gsplat
  # CPU budget (mapping/config.py explains every key). Lengths are fractions of the scene scale
  # (median depth of the first keyframe), never metres.
  sh_degree: 0         # 0..3; 0 = view-independent colour
  exposure: true       # per-keyframe affine colour correction (3x3 + 3)
  iters_per_keyframe: 30     # steps for a keyframe whose view the map does not explain at all ...
  explained_iters_fraction: 0.25 # ... times this for one it explains fully; in between in proportion to the
                                 # unexplained fraction of its pixels (Mapper.optimize). The closing refinement
                                 # fits the colour; these steps place the geometry. TUM 200 frames replayed
                                 # (bench/refinement.py, 91 keyframes): 30 against 40 maps in 28% less time at
                                 # PSNR -0.12 / -0.16 dB (keyframes / held-out)
  downsample: 2        # optimisation steps fit the keyframes at 1/downsample resolution; seeding and renders at
                       # full (TUM frames 0-39: 2.1x faster mapping, PSNR -0.03 dB)
  window: 5            # most recent keyframes in each window ...
  random_older: 2      # ... plus this many random older ones
  final_iters: 200     # closing colour refinement over all keyframes, coarse to fine: ...
  final_full_resolution: 0.25  # ... this fraction of its steps (the last) at full resolution, the rest at 1/downsample
                               # (TUM 200 frames, 91 keyframes replayed by bench/refinement.py: 40.5 s against 51.2 s
                               # all at full resolution, PSNR -0.04 / -0.04 dB keyframes / held-out)
  lr_means: 1.6e-4     # times the scene scale
  lr_log_scales: 2.0e-2
  lr_quats: 1.0e-3
  lr_opacity: 5.0e-2
  lr_sh_dc: 2.0e-2
  lr_sh_rest: 2.5e-4
  lr_exposure: 1.0e-3
  lambda_ssim: 0.2
  lambda_depth: 0.2
  lambda_iso: 10.0
  init_stride: 2       # one seed candidate per stride x stride pixels
  init_opacity: 0.5
  init_alpha_threshold: 0.5
  init_depth_tolerance: 0.1
  densify_every: 20    # steps; 0 = never
  densify_grad_threshold: 1.0e-3  # mean view-space gradient (NDC units, mapping/densify.py). Against 2e-3: demo
                                  # scene +1.0 and +1.2 dB in two sittings at 1.8x the Gaussians; TUM 200 frames
                                  # +0.1-0.2 dB at 2.1x, no slower (docs/RESULTS.md "Where the streaming map's dBs go")
  split_scale: 0.01
  prune_opacity: 0.005
  prune_scale: 0.5
  opacity_reset_every: 0     # global steps; 0 = never (CPU default, see mapping/config.py)
  opacity_reset_value: 0.01
  near: 0.01

backend:
  loop: true             # geometric loop closure (candidates from predicted flow, flow edges, residual test)
  global_ba: true        # LM global BA over all keyframes every `every` keyframes and at the end
  incremental: true      # a loop found between scheduled BAs is absorbed by iSAM2 (false: LM)
  every: 10              # keyframes between scheduled BAs
  window: 40             # a streaming BA (scheduled or after a loop) moves the newest this-many keyframes and holds
                         # the keyframes they share edges with, so its cost does not grow with the video; 0: every
                         # keyframe each time (cost per keyframe grows with the graph). The final BA is always global.
  loop_window: 16        # the BA after a loop found between scheduled BAs moves the newest this-many keyframes
                         # (with window > 0; the frontend then holds its window to the loop edges)
  iterations: 6          # LM iterations of a scheduled global BA
  final_iterations: 10   # LM iterations of the final global BA
  final_loop_rounds: 2   # then re-measure every loop edge from the corrected geometry and re-run it, this many times
                         # (synth --loop: ATE 6.4 -> 5.8 mm; a loop edge measured from drifted poses starts its flow far off)
  isam_iterations: 2     # extra iSAM2 update() calls after adding a loop
  robust: 0.5            # Huber threshold of the weighted flow residual (grid px)
  loop_min_gap: 8        # keyframe-id gap above which a pair may be a loop
  loop_recent: 4         # loop sources: the newest this-many keyframes
  loop_max_flow: 12.0    # candidate if the predicted mean grid flow (worse direction) is below this (grid px)
  loop_nms: 2            # an accepted loop pair suppresses pairs within this many ids on both sides
  max_loops: 2           # loop pairs added per detection (two directed edges each)
  loop_min_confidence: 0.3   # appearance check: least mean pooled flow confidence of a loop edge
  loop_inlier_px: 1.0    # residual test: inlier if the optimised reprojection error is below this (grid px)
  loop_min_inliers: 0.5  # residual test: least inlier fraction of a loop edge's observed pixels
  max_cost_ratio: 10.0   # an update multiplying the cost by more than this is rejected
  min_valid_fraction: 0.2  # an update leaving fewer constrained pixels in a keyframe is rejected
  min_gain: 0.001        # an LM BA lowering the flow cost by less than this fraction of it is not applied: without
                         # a loop it can only move what the frontend's edges barely determine (fgslam/backend/backend.py)
  # Map after an update (MapFollower): keyframes it bent get a short re-fit (mapping/mapper.py Mapper.refit says why)
  refit_steps: 2         # optimisation steps per bent keyframe; 0 = deformation only
  refit_rotation_deg: 0.1    # bent if rotated by more than this ... (synth --loop: 0.3 deg cost 1.3 dB; at 0.2 the
                             # final BA's sub-threshold moves cost 0.43 dB unrefitted: tests/test_backend_map.py)
  refit_shift: 0.0025    # ... or if its centre or its depth moved beyond the common rescaling by more than this x its
                         # median depth (synth --loop's final BA changes some keyframes' depth by 2.5%)

graph:
  plugins: []            # graph plug-ins: their factors join the frontend window, the global BAs and the loop updates
                         # (README "Extending the graph"): built-in names (sparse_depth, position_prior) or
                         # package.module:factory
  sparse_depth:          # metric depth at a few pixels per keyframe, as terms on its inverse depths: metric scale
    samples: 100         # grid pixels per keyframe with a depth sample, at most (random among those with depth)
    sigma: 0.02          # relative standard deviation of a sample's depth (a Kinect at 1-2 m: ~1-2%)
    folder: null         # depth images in metres, one per frame, named like mono.path's files; null: the dataset's depth
    png_scale: 5000.0    # folder: 16-bit PNG values are divided by this
    seed: 0
  position_prior:        # position fixes (GPS, motion capture) as factors on the keyframes' positions
    file: null           # TUM trajectory 'timestamp tx ty tz qx qy qz qw' in metres (the orientation is not used)
    sigma: 0.05          # metres: standard deviation of one fix
    max_gap: 1.5         # seconds: a keyframe gets a fix interpolated between the two around it when they are this close
    min_spread: 3.0      # the world is mapped onto the fixes (and they take the gauge) once the fixes of the keyframes
                         # spread (RMS about their mean) over this many sigma

pipeline:
  refine: false        # after the run's own evaluation, `fgslam refine` its map (the `refine:` section) into RUN/refined
  mode: async          # async: mapping on its own thread while tracking goes on (the trajectory is the sequential
                       # one; the map depends on thread timing). sequential: every run identical, and what
                       # Session(on_backend=...) needs. TUM frames 0-39: 246 s against 391 s wall, same trajectory.
  realtime: false      # frames at their timestamps' pace (a live source: as it delivers); tracking takes the newest
                       # and drops those it fell behind, counted and listed in run_info.json (`fgslam run --realtime`,
                       # fgslam/live/realtime.py). false: every frame, as fast as tracking goes

refine:                # `fgslam refine RUN` (and pipeline.refine): the finished map trained again (fgslam/refine.py)
  resolution: native   # native: the camera's own images | run: the run's resolution
  poses: refine        # refine: the views' poses follow the colour loss through the rasterizer too | fixed
  lr_pose: 1.0e-4      # Adam step of a view's pose correction: radians, and scene-scale units for translation
                       # (TUM 200 frames at 320x240, 150 s: PSNR keyframes 27.12 dB against 26.82 fixed, ATE
                       # 1.20 cm either way; 1e-3 and 3e-3 cost 0.1 / 0.5 dB for 0.02 cm: docs/RESULTS.md)
  views: keyframes     # keyframes | all: every frame but the held-out ones (each with an exposure of its own)
  iterations_per_view: 10  # steps, times the number of views, at most ...
  budget_s: 400.0      # ... and seconds of steps at most (TUM at 640x480: the whole command within 10 minutes)

viz:
  rerun: save          # off | save | spawn | connect ADDR
  image_stride: 2      # images logged at 1/stride resolution
  max_points: 20000    # Gaussians logged per map update, at most: the most opaque, as ellipsoids (45 bytes each)

eval:
  align: sim3          # sim3 | se3 | none: trajectory alignment before ATE
  max_diff: 0.02       # seconds: largest timestamp gap when associating estimate and GT poses
  lpips_net: alex      # alex | vgg | squeeze: LPIPS backbone (null metric with a reason if weights are absent)
  mesh_samples: 200000 # points sampled on each mesh for accuracy / completion
  mesh_threshold: 0.05 # metres: completion-ratio threshold
