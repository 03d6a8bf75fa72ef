"""BenchMARL for tocc_env (the optional ``benchmarl`` extra).

- :mod:`agents.benchmarl.task`: the ``tocc`` environment for BenchMARL, tasks ``paper`` and
  ``randomized`` (:class:`~agents.benchmarl.task.TOCCTask`), configured by the YAML files in
  ``conf/tocc/`` whose fields are the env's options.
- :mod:`agents.benchmarl.training`: the experiment the example script and the tests run.
- :mod:`agents.benchmarl.policy`: a BenchMARL checkpoint behind the policy protocol of
  :mod:`tocc_env.policy`, so ``tocc benchmark --policies`` runs it beside the other policies.

Importing this package imports nothing heavy; the modules above need BenchMARL.
"""
