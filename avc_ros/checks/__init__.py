"""The plug-ins' conformance checks (``avc conformance``): drivers (:mod:`.conformance`), estimators
(:mod:`.estimator_conformance`) and control laws (:mod:`.law_conformance`)."""
