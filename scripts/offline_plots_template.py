"""Build the HTML template that makes `dvc plots show` render without a network.

    python scripts/offline_plots_template.py      # writes .dvc/plots/offline.html

DVC's default page loads vega, vega-lite and vega-embed from a CDN; offline, every
interactive plot is blank. This script takes the same pinned releases DVC's renderer
asks for from the npm registry, checks each tarball against the registry's sha512
integrity recorded below, and writes one page with the three minified libraries
inline and DVC's ``{plot_divs}`` placeholder (no ``{scripts}`` placeholder, so DVC adds
no CDN tags). ``.dvc/config`` points ``plots.html_template`` at it. The generated file
is committed, so a clone needs neither this script nor a network; rerun it only to
change the pinned versions. The libraries are BSD-3-Clause (University of Washington
Interactive Data Lab); their licence headers are kept in the minified files.
"""

from __future__ import annotations

import base64
import hashlib
import io
import tarfile
import urllib.request
from pathlib import Path

#: name -> (version, file in the package, the registry's sha512 integrity of the tarball)
PINS = {
    "vega": ("5.20.2", "build/vega.min.js",
             "sha512-qmH7aD9GGPpssVdxL1xgcdxTbQzyRUeRR16Os385ymvQhiwCYQNA6+eXUPAZDTVLfk0RXu6Jzj6kUE5jQ80EVw=="),
    "vega-lite": ("5.2.0", "build/vega-lite.min.js",
                  "sha512-Yxcg8MvYfxHcG6BbkaKT0oVCIMIcE19UvqIsEwBmyd/7h2nzW7oRnID81T8UrY7hpDrIr6wa2JADOT2dhGNErw=="),
    "vega-embed": ("6.18.2", "build/vega-embed.min.js",
                   "sha512-wcDyQPE4J5aiCDc3/suH5RQDvrKkjuLkhzUcbOLwEkNF8/+pp17tS0JghzEvAPNRg+5aG1/N2ydixq8Lk3dOlg=="),
}
REGISTRY = "https://registry.npmjs.org"
OUT = Path(__file__).resolve().parents[1] / ".dvc" / "plots" / "offline.html"

PAGE = """<!DOCTYPE html>
<html>
<head>
    {refresh_tag}
    <meta charset="utf-8">
    <title>rwip: DVC plots (offline)</title>
    <!-- vega {vega}, vega-lite {vega_lite}, vega-embed {vega_embed}: inline, no network needed
         (scripts/offline_plots_template.py) -->
{libs}
    <style>
        table {{ border-spacing: 15px; }}
    </style>
</head>
<body>
    {plot_divs}
</body>
</html>
"""


def fetch(name: str, version: str, member: str, integrity: str) -> str:
    """The ``member`` file of package ``name@version``, checked against ``integrity``."""
    url = f"{REGISTRY}/{name}/-/{name}-{version}.tgz"
    with urllib.request.urlopen(url, timeout=60) as r:
        blob = r.read()
    algo, _, digest = integrity.partition("-")
    got = base64.b64encode(hashlib.new(algo, blob).digest()).decode()
    if got != digest:
        raise SystemExit(f"{url}: {algo} integrity {got} does not match the pinned {digest}")
    with tarfile.open(fileobj=io.BytesIO(blob), mode="r:gz") as tar:
        return tar.extractfile(f"package/{member}").read().decode("utf-8")


def main() -> None:
    libs = []
    for name, (version, member, integrity) in PINS.items():
        js = fetch(name, version, member, integrity)
        # Inline <script>: a literal "</script" inside the code would end the element.
        safe = js.replace("</script", "<\\/script")
        libs.append(f"    <script>\n{safe}\n    </script>")
    page = PAGE.format(refresh_tag="{refresh_tag}", plot_divs="{plot_divs}", libs="\n".join(libs),
                       vega=PINS["vega"][0], vega_lite=PINS["vega-lite"][0], vega_embed=PINS["vega-embed"][0])
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(page, encoding="utf-8")
    print(f"{OUT}: {len(page) / 1e3:.0f} kB")


if __name__ == "__main__":
    main()
