"""The kernels' warm-up leaves none of them to compile on a station's first frames."""
from ols_app.engine.vision import warmup


def test_warm_up_compiles_every_kernel():
    took = warmup.warm_up()
    assert took >= 0.0
    assert warmup.unready() == []
