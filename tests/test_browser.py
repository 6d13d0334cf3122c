"""A real browser: JupyterLab on 127.0.0.1 in headless Chromium runs a notebook with the R-P panel
of notebook 06 (``cavilib.plots.rp_widget``), moves the R0 slider and sees the figure change.

The notebook is a minimal one with the same widget and a closed-form model, so the test needs no
upstream run (06 needs 05's tracks). Needs Debian's ``chromium`` and ``chromium-driver`` and the
``selenium`` package (test extra); without the browser the test is skipped saying how to install it.
"""
import hashlib
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")

pytestmark = pytest.mark.skipif(
    not (CHROMIUM and DRIVER),
    reason="needs a headless browser: `apt-get install -y chromium chromium-driver` (Debian; "
           ".ci/run does it when run as root)")

CELLS = [
    "import numpy as np, pandas as pd\nfrom IPython.display import display\nfrom cavilib import plots",
    # measured lives and their median: sin^2 bubbles along the chord
    "x = np.linspace(0.05, 0.6, 40)\n"
    "tracks = pd.concat([pd.DataFrame({'bubble': b, 'x_c': x, 'area_mm2': (1 + 0.1 * b) * np.sin(np.pi * (x - 0.05) / 0.55) ** 2})\n"
    "                    for b in range(5)])\n"
    "median = pd.DataFrame({'x': x, 'median': np.sin(np.pi * (x - 0.05) / 0.55) ** 2, 'q25': 0.0, 'q75': 1.5})",
    # a closed-form model whose size scales with R0^2 (so the slider visibly changes the figure)
    "model = lambda R0, mode: {'curve': pd.DataFrame({'x_c': x, 'area_mm2': 10 * R0 ** 2 * np.sin(np.pi * (x - 0.05) / 0.55) ** 2}),\n"
    "    'x_max': 0.325, 'x_collapse': 0.6, 'R0_m': R0 * 1e-3, 'sigma': 0.64, 'area_max_mm2': 10 * R0 ** 2,\n"
    "    'x_rebounds': [], 'cavitates': True}",
    # notebook 06's rule: the panel only in a live front end (JupyterLab), the static figure else
    "print('live front end:', plots.live_kernel())\ndisplay(plots.rp_widget(tracks, median, model, R0_mm=0.3))",
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def lab(tmp_path):
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell(c) for c in CELLS]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, tmp_path / "panel.ipynb")
    port, token = _free_port(), "cavilib-browser-test"
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="module://matplotlib_inline.backend_inline",
               JUPYTER_CONFIG_DIR=str(tmp_path / "cfg"), JUPYTER_RUNTIME_DIR=str(tmp_path / "rt"))
    env.pop("CAVILIB_WIDGETS", None)   # let plots.live_kernel() decide, as in notebook 06
    cmd = [sys.executable, "-m", "jupyter", "lab", "--no-browser", "--ServerApp.ip=127.0.0.1",
           f"--ServerApp.port={port}", f"--IdentityProvider.token={token}",
           f"--ServerApp.root_dir={tmp_path}", "--LabApp.news_url=", "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate"]
    if os.getuid() == 0:
        cmd.append("--allow-root")
    log = open(tmp_path / "lab.log", "w")
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, cwd=tmp_path)
    try:
        for _ in range(120):
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                time.sleep(0.5)
        else:
            pytest.fail(f"JupyterLab did not start: {(tmp_path / 'lab.log').read_text()[-2000:]}")
        yield f"http://127.0.0.1:{port}/lab/tree/panel.ipynb?token={token}"
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


def _retry(wait, action):
    """Repeat ``action`` until it stops raising: on a loaded machine an element is often in the
    page before it can take a click (ElementNotInteractable, stale after a redraw)."""
    from selenium.common.exceptions import WebDriverException

    def attempt(_):
        try:
            action()
            return True
        except WebDriverException:
            return False

    wait.until(attempt)


def _figure_hash(driver):
    imgs = driver.find_elements("css selector", ".jp-OutputArea img")
    srcs = [i.get_attribute("src") or "" for i in imgs]
    return hashlib.sha256("".join(srcs).encode()).hexdigest() if any(srcs) else None


def test_r0_slider_redraws_the_figure_in_chromium(lab, tmp_path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import WebDriverWait
    from selenium.common.exceptions import TimeoutException

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", f"--user-data-dir={tmp_path / 'chromium'}",
                 "--window-size=1400,1000"):
        opts.add_argument(flag)
    driver = webdriver.Chrome(service=Service(executable_path=DRIVER), options=opts)
    try:
        driver.get(lab)
        wait = WebDriverWait(driver, 45, poll_frequency=0.5)
        wait.until(lambda d: d.find_elements("css selector", ".jp-Notebook .jp-Cell"))
        # wait for the kernel to be idle, then run all cells with Shift+Enter from the first one
        wait.until(lambda d: d.find_elements("css selector", ".jp-Notebook-ExecutionIndicator[data-status='idle']")
                   or d.find_elements("css selector", "[data-status='idle']"))
        def run_all_cells():
            # JupyterLab's own menu entry (Run > Run All Cells): no keyboard focus involved
            run = [e for e in driver.find_elements("css selector", ".lm-MenuBar-itemLabel")
                   if e.text.strip() == "Run"][0]
            run.click()
            item = WebDriverWait(driver, 10, poll_frequency=0.25).until(
                lambda d: [e for e in d.find_elements("css selector", ".lm-Menu-itemLabel")
                           if e.text.strip() == "Run All Cells"])[0]
            item.click()

        slider = ".widget-slider .noUi-handle, .widget-hslider .noUi-handle"
        for attempt in range(3):  # a run request sent before the kernel is ready can be lost
            _retry(wait, run_all_cells)
            try:
                WebDriverWait(driver, 40, poll_frequency=0.5).until(
                    lambda d: d.find_elements("css selector", slider))
                break
            except TimeoutException:
                if attempt == 2:
                    raise
        before = wait.until(_figure_hash)
        outputs = " ".join(e.text for e in driver.find_elements("css selector", ".jp-OutputArea-output"))
        assert "live front end: True" in outputs
        info = driver.find_element("css selector", ".widget-html-content").text
        assert "model cavitates" in info and "rebounds" in info
        # move the R0 slider with the keyboard (as a person would): the panel redraws
        def press_right():
            h = driver.find_elements("css selector", ".widget-slider .noUi-handle, .widget-hslider .noUi-handle")[0]
            h.click()
            for _ in range(10):
                h.send_keys(Keys.ARROW_RIGHT)

        _retry(wait, press_right)
        wait.until(lambda d: (_figure_hash(d) or before) != before)
        after = _figure_hash(driver)
        readout = driver.find_element("css selector", ".widget-readout").text
        assert after != before and float(readout) > 0.3
    finally:
        driver.quit()
