# Session recorder (probemde_nodes session_recorder): every ProbeMDE topic to a rosbag2 MCAP bag.
session_recorder:
  ros__parameters:
    bag: session_bag
    topics: [""]            # empty = every ProbeMDE topic
    flush_interval_s: 0.5   # seconds between writes to the bag file: what a killed (SIGKILL) recorder may lose
