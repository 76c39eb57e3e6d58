"""What every package shares, without ROS: kernel cache, parameters, world layout, paths.

``jit`` (the numba decorator and its cache), ``params`` (parameter dataclasses as ROS
parameters and YAML), ``world`` (the packed arrays of the world and the episode status),
``scenarios`` (the road and traffic parameters of the scenarios) and ``path`` (the quintic
lateral path that the planner writes and everyone else reads).
"""
