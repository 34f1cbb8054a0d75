"""The installed version of wmr-ftc (``package_version``), recorded in every result and store."""

from __future__ import annotations


def package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("wmr-ftc")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "0+unknown"
