"""Recordings analysed and drawn, without ROS: metrics, faults and explanations of a bag (:mod:`.analyze`),
the figures (:mod:`.plotting`, drawn in a child process by :mod:`.plot_worker`), the metrics file
(:mod:`.output`) and the plan of a replay (:mod:`.replay`)."""
