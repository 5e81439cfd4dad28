"""Device URLs of the form ``scheme://where?key=value&...``, for the drivers.

``oak://MXID?fps=10``, ``uvc:///dev/video0?width=1280&height=720``,
``ptu:///dev/ttyUSB0?baud=9600``: :func:`split_device_url` checks the scheme
and returns where the device is and its options; :class:`UrlOptions` takes
typed values out of them and refuses options nobody took, naming the URL.
:func:`parse_device_url` also reads the short form ``sim:ur5e?seed=2``, and
is how the device registry finds a URL's scheme.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar
from urllib.parse import parse_qs, urlsplit

T = TypeVar("T")


class UrlOptions:
    """The query options of a device URL; every ``pop_*`` raises ``ValueError``
    naming the URL and the option when the value does not parse."""

    def __init__(self, url: str, options: dict[str, str]) -> None:
        self.url = url
        self._options = options

    def __contains__(self, key: str) -> bool:
        return key in self._options

    def _pop(self, key: str, convert: Callable[[str], T], kind: str) -> T:
        text = self._options.pop(key)
        try:
            return convert(text)
        except ValueError:
            raise ValueError(f"{self.url!r}: option {key}={text!r} is not {kind}") from None

    def pop_int(self, key: str) -> int:
        return self._pop(key, int, "an integer")

    def pop_float(self, key: str) -> float:
        return self._pop(key, float, "a number")

    def pop_str(self, key: str) -> str:
        return self._options.pop(key)

    def pop_bool(self, key: str) -> bool:
        return self._options.pop(key).lower() not in ("0", "false", "no", "off")

    def pop_size(self, key: str) -> tuple[int, int]:
        """``WxH``, e.g. ``1280x720``."""

        def size(text: str) -> tuple[int, int]:
            w, sep, h = text.lower().partition("x")
            if not sep:
                raise ValueError(text)
            return int(w), int(h)

        return self._pop(key, size, "a size WxH")

    def pop_floats(self, key: str, n: int) -> list[float]:
        """``n`` comma-separated numbers, e.g. ``0,0,0.05``."""

        def floats(text: str) -> list[float]:
            values = [float(v) for v in text.split(",")]
            if len(values) != n:
                raise ValueError(text)
            return values

        return self._pop(key, floats, f"{n} comma-separated numbers")

    def finish(self) -> None:
        """Refuse whatever option was not taken."""
        if self._options:
            raise ValueError(f"{self.url!r}: unknown options {sorted(self._options)}")


def split_device_url(url: str, scheme: str) -> tuple[str, UrlOptions]:
    """``scheme://where?options`` -> ``where`` (host and path joined) and the options."""
    parts = urlsplit(url)
    if parts.scheme != scheme:
        raise ValueError(f"not a {scheme}:// URL: {url!r}")
    options = {key: values[-1] for key, values in parse_qs(parts.query).items()}
    return parts.netloc + parts.path, UrlOptions(url, options)


def parse_device_url(url: str) -> tuple[str, str, UrlOptions]:
    """``scheme`` (lower case), what follows it (``sim:ur5e`` -> ``ur5e``, ``ur://host``
    -> ``host``) and the query options."""
    head, _, query = url.partition("?")
    if "://" in head:
        scheme, rest = head.split("://", 1)
    else:
        scheme, _, rest = head.partition(":")
    options = {key: values[-1] for key, values in parse_qs(query).items()}
    return scheme.lower(), rest, UrlOptions(url, options)
