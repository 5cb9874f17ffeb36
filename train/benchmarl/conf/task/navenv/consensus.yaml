# navenv/consensus: ten agents on a ring (navenv.scenarios.consensus), 200 decisions of 50 ms.
defaults:
  - navenv_consensus_config
  - _self_

scenario: consensus
scenario_kwargs:
  num_agents: 10
  graph: ring
# auto: the algorithm picks (continuous -> threshold mode, discrete -> broadcast mode);
# threshold or broadcast fix the mode (then only the algorithms of that action space run).
action_mode: auto
comm_cost: 0.5
# Decisions per episode (null: the env's horizon of 10 s / decision_period); max_steps follows it.
max_cycles: null
# Add the privileged global state (the MAPPO / MADDPG critics and the QMIX mixer read it).
return_state: true
# Any other keyword of navenv.parallel_env (channel, observe_age, reward_scope, ...).
env_kwargs: {}
