"""A loopback bench with a run folder to apply, and headless Chromium (Debian's) to open the page.

The browser tests skip, saying why, where /usr/bin/chromium, /usr/bin/chromedriver or selenium is
missing (``.ci/run`` installs Chromium). Chromium starts with the flags this offline machine needs
and a fresh profile; nothing it loads comes from outside 127.0.0.1.
"""

import shutil
import tempfile
from pathlib import Path

import pytest

from tests.hardware.conftest import FAST_ROBOT, FAST_VNA  # noqa: F401

CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--window-size=1300,1000")


@pytest.fixture(scope="session")
def easy2():
    from tunekit.filters.coupling_matrix import CouplingMatrixFilter

    return CouplingMatrixFilter(preset="easy-2", dtype="float64")


@pytest.fixture
def loop(easy2):
    """A detuned unit (7 dB short of the spec at power-up)."""
    from tunekit.hardware.loopback import LoopbackBench

    with LoopbackBench(filter_model=easy2, unit_seed=3, start=[-1.5, 1.8], lifetime_s=120) as loopback:
        yield loopback


@pytest.fixture
def run_dir(fresh_plugins, tmp_path):
    """A run folder whose agent is coordinate search (a classical tuner: no checkpoint) on easy-2."""
    from tunekit.recipe import recipe_from_dict
    from tunekit.runfolder import RunFolder

    recipe = recipe_from_dict({"name": "demo", "seed": 1,
                               "filter": {"kind": "coupling-matrix", "preset": "easy-2", "dtype": "float64"},
                               "observation": {"kind": "s11-db"}, "agent": {"kind": "coordinate-search", "objective": "worst"},
                               "env": {"max_steps": 60}})
    folder = RunFolder.create("demo", root=tmp_path / "runs", out=tmp_path / "runs" / "demo")
    folder.start(recipe, fresh_plugins.versions(), "cpu")
    return folder.path


@pytest.fixture
def bench_file(loop, tmp_path):
    import tomli_w

    table = loop.bench_table(vna=FAST_VNA, robot=FAST_ROBOT, fsync=False)
    for key in ("passband_mhz", "return_loss_db"):  # the spec comes from the trained filter
        table.pop(key)
    path = tmp_path / "bench.toml"
    path.write_text(tomli_w.dumps({"hardware": table}))
    return path


@pytest.fixture
def browser(tmp_path):
    """A headless Chromium driven through chromedriver (selenium)."""
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not Path(p).exists()]
    if missing:
        pytest.skip(f"{' and '.join(missing)} not installed: apt-get install -y --no-install-recommends chromium "
                    "chromium-driver (.ci/run does)")
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed: pip install -e '.[test]'")
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    profile = tempfile.mkdtemp(prefix="tunekit-chromium-")
    for flag in (*CHROMIUM_FLAGS, f"--user-data-dir={profile}"):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    driver.set_page_load_timeout(120)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def wait_for(driver, condition, what: str, timeout_s: float = 120.0):
    """Wait until ``condition(driver)`` is truthy (its value), failing with ``what`` if it never is."""
    from selenium.common.exceptions import TimeoutException
    from selenium.webdriver.support.ui import WebDriverWait

    try:
        return WebDriverWait(driver, timeout_s, poll_frequency=0.1).until(condition)
    except TimeoutException:
        raise AssertionError(f"the page never showed {what}; it shows: {driver.find_element('tag name', 'body').text!r}") from None


def screenshot(driver, path: Path) -> Path:
    """Keep what the page shows as a test artefact (its path is printed: pytest -s, or the failure report)."""
    driver.save_screenshot(str(path))
    print(f"screenshot: {path}")
    return path
