"""Device URL options (drivers.url_options), as the oak://, uvc:// and ptu:// drivers use them."""

from __future__ import annotations

import pytest

from drivers.url_options import split_device_url


def test_where_and_typed_options():
    where, options = split_device_url(
        "oak://1844301011?fps=10&rgb=1280x720&focus=120&lock=no&offset=0,0,0.05&mode=rgb", "oak"
    )
    assert where == "1844301011"
    assert options.pop_float("fps") == 10.0
    assert options.pop_size("rgb") == (1280, 720)
    assert options.pop_int("focus") == 120
    assert options.pop_bool("lock") is False
    assert options.pop_floats("offset", 3) == [0.0, 0.0, 0.05]
    assert "mode" in options and options.pop_str("mode") == "rgb"
    options.finish()
    assert split_device_url("ptu:///dev/ttyUSB0", "ptu")[0] == "/dev/ttyUSB0"
    assert split_device_url("uvc://", "uvc")[0] == ""


def test_errors_name_the_url_and_the_option():
    with pytest.raises(ValueError, match="not a uvc:// URL"):
        split_device_url("oak://", "uvc")
    _, options = split_device_url("oak://?fps=fast&rgb=1280&offset=1,2&zoom=2", "oak")
    with pytest.raises(ValueError, match=r"'oak://\?fps=fast.*fps='fast' is not a number"):
        options.pop_float("fps")
    with pytest.raises(ValueError, match="rgb='1280' is not a size WxH"):
        options.pop_size("rgb")
    with pytest.raises(ValueError, match="not 3 comma-separated numbers"):
        options.pop_floats("offset", 3)
    with pytest.raises(ValueError, match=r"unknown options \['zoom'\]"):
        options.finish()
