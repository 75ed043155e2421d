"""investigations/op_profile.py finds a compiled loop's body and classes its operations."""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import op_profile  # noqa: E402


def _compiled_loop_text() -> str:
    def step(carry, _):
        hidden, kernel = carry
        q = hidden @ kernel  # [10, 500] x [500, 12]: a matrix product
        return (hidden * 0.5 + q[:, :1], kernel * 0.9999), None  # loops over both

    carry = (jnp.ones((10, 500)), jnp.ones((2, 500, 12))[0])
    run = jax.jit(lambda c: jax.lax.scan(step, c, None, length=7)[0])
    return run.lower(carry).compile().as_text()


def test_the_loop_body_holds_a_product_and_a_head_loop():
    ops = op_profile.body_ops(_compiled_loop_text())
    classes = {info["class"] for info in ops.values()}
    assert "matmul" in classes
    assert "head_elementwise" in classes  # the [500, 12] scaling
    assert all(info["class"] in op_profile.CLASSES for info in ops.values())


def test_classify_by_shape():
    comps = {}
    head = "  %f = f32[1,2,500,12]{3,2,1,0} fusion(%a), kind=kLoop, calls=%c"
    rows = "  %g = f32[20,1,500]{2,1,0} fusion(%a), kind=kLoop, calls=%c"
    small = "  %h = s32[1,2]{1,0} fusion(%a), kind=kLoop, calls=%c"
    assert op_profile.classify(head, comps) == "head_elementwise"
    assert op_profile.classify(rows, comps) == "table_rows"
    assert op_profile.classify(small, comps) == "other"
    assert op_profile.classify("  %d = f32[2,12]{1,0} dot(%x, %y)", comps) == "matmul"
    assert op_profile.classify("  %k = s32[7]{0} copy(%x)", comps) == "copy"
