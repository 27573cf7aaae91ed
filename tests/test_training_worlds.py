"""Training on a pool of generated worlds: each episode flies one of them, the plant sees its obstacles."""
import numpy as np

from mapless.training.env import VectorAUVEnv
from mapless.training.ppo import world_pool


def test_episodes_fly_the_pool_worlds_with_their_obstacles():
    pool = world_pool("rocks", 3, seed=7)
    assert len(pool) == 3 and all(w.obstacles for w in pool)
    assert [w.obstacles_string() for w in world_pool("rocks", 3, seed=7)] == [w.obstacles_string() for w in pool]
    env = VectorAUVEnv("training", 16, seed=1, worlds=pool)
    env.reset()
    worlds = {ep.world for ep in env.episodes}
    assert worlds - {-1}, "some episodes must fly a generated world"
    for i, ep in enumerate(env.episodes):
        w = env._world(ep.world)
        n, e, _ = ep.pose
        # the plant's geometry is that world's: its clearance at the start equals the world's own
        assert env.plant.point_clearance(i, (n, e)) == w.point_clearance(n, e)
    obs, *_ = env.step(np.zeros((16, 2), dtype=np.float32))
    assert obs.shape == (16, 15) and np.isfinite(obs).all()


def test_resume_state_carries_the_world():
    pool = world_pool("bars", 2, seed=3)
    env = VectorAUVEnv("training", 4, seed=2, worlds=pool)
    env.reset()
    for _ in range(5):
        obs, *_ = env.step(np.full((4, 2), 0.5, dtype=np.float32))
    state = env.state_dict()
    other = VectorAUVEnv("training", 4, seed=99, worlds=pool)
    np.testing.assert_array_equal(other.load_state_dict(state), obs)
