"""Test support shipped with the package: what the tests and the runners' hidden `--env-factory`
need. `fakes` holds small fakes (`PointReachEnv`, the `--env-factory` target
`silo.testing.fakes:PointReachEnv`, and its demos); `runs` the shared run helpers (random replay
episodes, training on the fake env, the signal script); `twin_pusher` the closed-loop pusher that
shows the real push's twin can be done."""
