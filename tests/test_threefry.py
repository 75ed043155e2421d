"""The unrolled CPU lowering of threefry gives JAX's own bits."""

import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np

from train.algos import threefry

DRAWS = """
import json, jax, jax.numpy as jnp
{setup}
@jax.jit
def draws(key):
    k1, k2, k3 = jax.random.split(key, 3)
    return (jax.random.key_data(jax.random.split(k1, 5)), jax.random.randint(k2, (7,), 0, 1000),
            jax.random.uniform(k3, (3,)), jax.random.bits(jax.random.fold_in(k3, 9), (4,)))
out = [jnp.ravel(x).tolist() for x in draws(jax.random.key(1234))]
text = draws.lower(jax.random.key(0)).compile().as_text()
print(json.dumps({{"draws": out, "loops": text.count(" while(")}}))
"""


def run_draws(setup: str) -> dict:
    code = DRAWS.format(setup=setup)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def test_unrolled_threefry_gives_the_default_bits_without_loops():
    stock = run_draws("")
    unrolled = run_draws("from train.algos import threefry; assert threefry.unroll_on_cpu()")
    assert unrolled["draws"] == stock["draws"]
    if jax.default_backend() == "cpu":
        assert stock["loops"] > 0  # the rolled lowering this replaces
        assert unrolled["loops"] == 0


def test_trainer_registers_it():
    import train.algos.dqn  # noqa: F401

    assert threefry.UNROLLED
    key = jax.random.key(7)
    eager = np.asarray(jax.random.key_data(jax.random.split(key)))
    jitted = np.asarray(jax.jit(lambda k: jax.random.key_data(jax.random.split(k)))(key))
    np.testing.assert_array_equal(eager, jitted)
    assert jnp.asarray(eager).dtype == jnp.uint32
