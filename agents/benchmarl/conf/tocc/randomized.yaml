# tocc/randomized: a new random world (objects, speeds, disturbance) at every reset.
# Every field is an option of tocc_env.parallel_env; agents.benchmarl.task.RandomizedConfig checks them.
n_robots: 4             # team size: every world drawn has this many robots
reward: team            # team (−H_t), marginal (difference reward) or cell (misaligned)
reward_scale: 10000.0   # rewards are divided by this
n_neighbors: 4          # Voronoi neighbours in each robot's observation
risk_patch: 0           # side of the egocentric risk patch in the observation (0: none)
frame_skip: 10          # control steps of 0.01 s per env step: the policy acts every 0.1 s
horizon: 60.0           # episode length, s
resolution: 100         # grid points per side of the quadrature of H_t
accident_rate: 0.0      # accidents per second (phase 2); 0: coverage only
backend: native         # native (CoverageTorchEnv, all worlds batched) or pettingzoo (PettingZooWrapper)
