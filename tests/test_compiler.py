"""jaxsph.compiler (XLA options of jaxsph's own programs) and jaxsph.smallmat (short products)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import compiler, smallmat


@pytest.mark.parametrize("shape_a,shape_b", [((7, 4), (4, 2)), ((7, 3), (3,)), ((2, 5, 3), (3, 6)), ((7, 0), (0, 2))])
def test_small_matmul_is_the_matrix_product(shape_a, shape_b):
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=shape_a), rng.normal(size=shape_b)
    got = np.asarray(jax.jit(smallmat.matmul)(a, b))
    assert got.shape == (a @ b).shape
    np.testing.assert_allclose(got, a @ b, rtol=1e-12, atol=1e-12)  # float64: round-off of <= 6 terms


def test_small_matmul_refuses_mismatched_shapes():
    with pytest.raises(ValueError, match="3 columns, b has 2 rows"):
        smallmat.matmul(np.ones((4, 3)), np.ones((2, 2)))


def test_compiled_with_the_cpu_options_and_same_result():
    def f(x, n):  # a thin product and a row sum: XLA:CPU's default makes a YNNPACK fusion of it (jax 0.10)
        return jnp.sum((x @ n) * x[:, :2], 1)

    x, n = jnp.linspace(0.0, 1.0, 4000).reshape(1000, 4), jnp.ones((4, 2))
    np.testing.assert_allclose(np.asarray(compiler.jit(f)(x, n)), np.asarray(jax.jit(f)(x, n)), rtol=1e-14)
    opts = compiler.options()
    if jax.default_backend() != "cpu":
        assert opts == {}
        return
    assert set(opts) <= set(compiler.CPU_OPTIONS)
    if "__ynn_fusion" in jax.jit(f).lower(x, n).compile().as_text():  # this XLA has them: ours go without
        assert opts["xla_cpu_experimental_ynn_fusion_type"] == ""
        assert "__ynn_fusion" not in compiler.jit(f).lower(x, n).compile().as_text()


def test_a_compiler_jit_function_composes_with_jit_grad_and_vmap():
    def f(x, n):
        return jnp.sum((x @ n) * x[:, :2])

    g = compiler.jit(f)
    x, n = jnp.linspace(0.0, 1.0, 40).reshape(10, 4), jnp.ones((4, 2))
    want = f(x, n)
    np.testing.assert_allclose(jax.jit(lambda a: g(a, n))(x), want, rtol=1e-14)
    np.testing.assert_allclose(jax.jit(lambda: g(x, n))(), want, rtol=1e-14)  # concrete arguments, nested
    np.testing.assert_allclose(jax.grad(lambda a: g(a, n))(x), jax.grad(f)(x, n), rtol=1e-14)
    np.testing.assert_allclose(jax.vmap(lambda a: g(a, n))(jnp.stack([x, 2 * x])), [want, f(2 * x, n)], rtol=1e-14)
    # jaxsph's jit of a vmap of jaxsph's jit (a batch's observables, jaxsph.batch)
    np.testing.assert_allclose(compiler.jit(jax.vmap(g, in_axes=(0, None)))(jnp.stack([x, 2 * x]), n),
                               [want, f(2 * x, n)], rtol=1e-14)


def test_compiled_programs_are_kept_per_function_and_argument_shapes(monkeypatch):
    """compiler.compiled: the same jitted function with arguments of the same structure,
    shapes and dtypes (other values) gets the executable compiled before, which computes
    with the new values; another shape or dtype compiles anew; at most EXECUTABLES_KEPT are kept."""
    f = compiler.jit(lambda x, k: x * k)
    a = compiler.compiled(f, jnp.ones(3), jnp.asarray(2.0))
    b = compiler.compiled(f, jnp.arange(3.0), jnp.asarray(5.0))
    assert a is b
    np.testing.assert_allclose(np.asarray(b(jnp.arange(3.0), jnp.asarray(5.0))), [0.0, 5.0, 10.0])
    assert compiler.compiled(f, jnp.ones(4), jnp.asarray(2.0)) is not a
    assert compiler.compiled(f, jnp.ones(3, jnp.float32), jnp.asarray(2.0)) is not a
    monkeypatch.setattr(compiler, "EXECUTABLES_KEPT", 2)
    for n in range(5, 9):
        compiler.compiled(f, jnp.ones(n), jnp.asarray(1.0))
    assert compiler.compiled(f, jnp.ones(3), jnp.asarray(2.0)) is not a  # dropped, compiled again
