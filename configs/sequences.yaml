# Named sequences for `--seq NAME` (gtsam_mamd/data/registry.py). Names are case-insensitive.
#
#   format      replica_multiagent | tum | euroc | rgbd_folder | image_folder | video
#   path        relative to the root below
#   root        data (default): --data-root, else $MAMD_DATA, else ./data
#               shared: $MAMD_SHARED_DATA, else <repository>/../shared/data
#   agent       0-based agent id (name suffix agentK is agent K-1)
#   start/stop  frame range [start, stop) of the recording, stop exclusive
#   max_frames  the dataset's frame limit within that range (dataset.subsample and
#               dataset.max_frames of the run config apply after it)
#   options     loader options: camera ({width, height, fx, fy, cx, cy, dist} or a calibration
#               YAML), preset (replica | aria: the default camera when there is no camera.json),
#               depth_scale (stored units per metre), rate (Hz, for index/rate timestamps),
#               gt (a TUM ground-truth file, relative to the sequence folder), square (square frames
#               go to the network square instead of 4:3; default: true for the aria preset/camera)
#   dataset     the dataset's name in messages (default: the first component of path)
#
# Replica/Aria/synthetic timestamps are index / 30 Hz unless camera.json or options give a rate.

sequences:
  # ReplicaMultiagent (CP-SLAM's scenes as MAGiC-SLAM hosts them), 2500 frames per part;
  # Office-0 is limited to its first 1500 frames as in the paper.
  apt0_agent1: {format: replica_multiagent, path: ReplicaMultiagent/Apart-0/apart_0_part1, agent: 0, max_frames: 2500, options: {preset: replica}}
  apt0_agent2: {format: replica_multiagent, path: ReplicaMultiagent/Apart-0/apart_0_part2, agent: 1, max_frames: 2500, options: {preset: replica}}
  apt1_agent1: {format: replica_multiagent, path: ReplicaMultiagent/Apart-1/apart_1_part1, agent: 0, max_frames: 2500, options: {preset: replica}}
  apt1_agent2: {format: replica_multiagent, path: ReplicaMultiagent/Apart-1/apart_1_part2, agent: 1, max_frames: 2500, options: {preset: replica}}
  apt2_agent1: {format: replica_multiagent, path: ReplicaMultiagent/Apart-2/apart_2_part1, agent: 0, max_frames: 2500, options: {preset: replica}}
  apt2_agent2: {format: replica_multiagent, path: ReplicaMultiagent/Apart-2/apart_2_part2, agent: 1, max_frames: 2500, options: {preset: replica}}
  off0_agent1: {format: replica_multiagent, path: ReplicaMultiagent/Office-0/office_0_part1, agent: 0, max_frames: 1500, options: {preset: replica}}
  off0_agent2: {format: replica_multiagent, path: ReplicaMultiagent/Office-0/office_0_part2, agent: 1, max_frames: 1500, options: {preset: replica}}

  # AriaMultiagent (built from Aria Digital Twin), 500 frames per agent; agentK is agent_{K-1}.
  room0_agent1: {format: replica_multiagent, path: AriaMultiagent/room0/agent_0, agent: 0, max_frames: 500, options: {preset: aria}}
  room0_agent2: {format: replica_multiagent, path: AriaMultiagent/room0/agent_1, agent: 1, max_frames: 500, options: {preset: aria}}
  room0_agent3: {format: replica_multiagent, path: AriaMultiagent/room0/agent_2, agent: 2, max_frames: 500, options: {preset: aria}}
  room1_agent1: {format: replica_multiagent, path: AriaMultiagent/room1/agent_0, agent: 0, max_frames: 500, options: {preset: aria}}
  room1_agent2: {format: replica_multiagent, path: AriaMultiagent/room1/agent_1, agent: 1, max_frames: 500, options: {preset: aria}}
  room1_agent3: {format: replica_multiagent, path: AriaMultiagent/room1/agent_2, agent: 2, max_frames: 500, options: {preset: aria}}

  # Our synthetic scene (gtsam_mamd/data/synth writes it, with a camera.json per part).
  synth_agent1: {format: replica_multiagent, path: SynthMultiagent/synth_room/synth_room_part1, agent: 0}
  synth_agent2: {format: replica_multiagent, path: SynthMultiagent/synth_room/synth_room_part2, agent: 1}
  synth_agent3: {format: replica_multiagent, path: SynthMultiagent/synth_room/synth_room_part3, agent: 2}

  # The real HoloLens RGB-D clip in the shared data folder (160 frames at a nominal 10 Hz):
  # two agents that overlap on frames 60-99.
  holo_agent1: {format: rgbd_folder, root: shared, path: hololens_000, agent: 0, start: 0, stop: 100, options: {rate: 10.0, depth_scale: 1000.0}}
  holo_agent2: {format: rgbd_folder, root: shared, path: hololens_000, agent: 1, start: 60, stop: 160, options: {rate: 10.0, depth_scale: 1000.0}}

  # TUM RGB-D, single agent (MASt3R-SLAM's layout: data/tum/rgbd_dataset_freiburgN_...).
  fr1_360:    {format: tum, path: tum/rgbd_dataset_freiburg1_360}
  fr1_desk:   {format: tum, path: tum/rgbd_dataset_freiburg1_desk}
  fr1_desk2:  {format: tum, path: tum/rgbd_dataset_freiburg1_desk2}
  fr1_floor:  {format: tum, path: tum/rgbd_dataset_freiburg1_floor}
  fr1_plant:  {format: tum, path: tum/rgbd_dataset_freiburg1_plant}
  fr1_room:   {format: tum, path: tum/rgbd_dataset_freiburg1_room}
  fr1_rpy:    {format: tum, path: tum/rgbd_dataset_freiburg1_rpy}
  fr1_teddy:  {format: tum, path: tum/rgbd_dataset_freiburg1_teddy}
  fr1_xyz:    {format: tum, path: tum/rgbd_dataset_freiburg1_xyz}
  fr2_xyz:    {format: tum, path: tum/rgbd_dataset_freiburg2_xyz}
  fr3_office: {format: tum, path: tum/rgbd_dataset_freiburg3_long_office_household}

  # EuRoC MAV, single agent (data/euroc/MH_01_easy/mav0/...); ground truth from
  # state_groundtruth_estimate0, moved to the cam0 frame.
  mh_01: {format: euroc, path: euroc/MH_01_easy}
  mh_02: {format: euroc, path: euroc/MH_02_easy}
  mh_03: {format: euroc, path: euroc/MH_03_medium}
  mh_04: {format: euroc, path: euroc/MH_04_difficult}
  mh_05: {format: euroc, path: euroc/MH_05_difficult}
  v1_01: {format: euroc, path: euroc/V1_01_easy}
  v1_02: {format: euroc, path: euroc/V1_02_medium}
  v1_03: {format: euroc, path: euroc/V1_03_difficult}
  v2_01: {format: euroc, path: euroc/V2_01_easy}
  v2_02: {format: euroc, path: euroc/V2_02_medium}
  v2_03: {format: euroc, path: euroc/V2_03_difficult}
