"""Example plug-ins of avc_ros, one per kind (docs/extending.md walks through them):

- ``offset_sim`` (driver): the simulated plant with encoders zeroed off the carts' rest positions;
- ``banded_algebraic`` (estimator): the chapter's identifier, whose estimate is fed forward only inside the
  frequency band the user knows the disturbance to lie in;
- ``faded_chapter`` (control law): the chapter's certainty-equivalence law, whose feed-forward fades in over a
  set time after each new estimate instead of switching on at once.
"""
