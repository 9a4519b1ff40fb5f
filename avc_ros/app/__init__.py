"""The application: the ``avc`` command line (:mod:`.cli`), the process graph of ``avc run`` (:mod:`.graph`,
:mod:`.graph_plan`, which ``launch/avc.launch.py`` shares) and the identification run (:mod:`.identify_plant`)."""
