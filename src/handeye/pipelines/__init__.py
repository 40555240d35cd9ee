"""handeye.pipelines: the long jobs that combine stages, the top layer below the CLI: the
collection schedule (:mod:`.loop`: collect, refit, collect with the servo), the whole paper
in one command (:mod:`.reproduce`), servo attempts drawn as in Fig. 3 (:mod:`.servo`) and
the built-in demonstration (:mod:`.demo`). They share one Ray session
(:func:`handeye.ray_session.ray_session`) and one report writer (:mod:`handeye.report`)."""
