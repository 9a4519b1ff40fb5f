"""The comparison harness of bench/peers_bench.py and its tests, outside the numerics core: the cancellers that
take the flatness law's feed-forward slot (:mod:`.cancellers`), the offline closed loop with one of them
(:mod:`.closed_loop`) and the Cramer-Rao bound on omega and F0 (:mod:`.crb`); its changing disturbances are
the plant's own (:class:`avc_ros.core.plant.VaryingDisturbance`). The peer estimators themselves are in
:mod:`avc_ros.core.peers`, registered as built-in estimators.
"""
