"""Network and domain tools: ROS domain locks (:mod:`.domains`), the off-loop processes' Fast DDS profile
(:mod:`.transport`), network namespaces and delays for the multi-host tests (:mod:`.netns`, :mod:`.netdelay`)
and the Foxglove live server (:mod:`.live`, :mod:`.live_relay`)."""
