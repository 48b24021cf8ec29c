"""Shield a random agent on the built-in lane keeping env and report what the shield did.

Run: ``python examples/shield_any_agent.py``
"""

import gymnasium as gym

import rsca_gym

env = rsca_gym.SafetyWrapper(gym.make("rsca_gym/LaneKeeping-v1", scenario=rsca_gym.showcase_scenario()))
obs, info = env.reset(seed=0)
done = False
while not done:
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    done = terminated or truncated
ep = info["shield"]["episode"]
print(
    f"steps {ep['steps']}, interventions {ep['interventions']} ({100 * ep['intervention_rate']:.0f} %), "
    f"detections {ep['detections']}, violation on the last step: {info['constraint_violation']}"
)
