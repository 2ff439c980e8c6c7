#!/usr/bin/python3
"""The operator console in a real browser (issue 14).

Drives Debian's chromium through chromedriver with Selenium against a
running `lightstage serve --sim`. As an operator: a wrong token then the
right one, a session with one bad field and its error beside that field, a
take on every camera with progress and thumbnails, segment marks by button
and by shortcut, a camera's larger preview, one-click abort. As a viewer
(issue 28): every control that plans, starts, stops, aborts or marks is
disabled with the reason shown, while the take an operator starts is
followed over the event stream and its thumbnails load (the session
cookie). Both browser consoles free of errors. Screenshots at 1280x800 go
to --screenshots.

Run by daemon/tests/console_browser.rs; by hand:
    /usr/bin/python3 tests/console/console_test.py --url http://127.0.0.1:8460 \
        --token "$(lightstage token add op --scope operator)" \
        --viewer-token "$(lightstage token add watcher --scope viewer)" \
        --screenshots /tmp/shots    # after systemctl reload / kill -HUP

Prints the take's id as the last line of stdout, as JSON.
Exit status 0 when every check held.
"""

import argparse
import json
import os
import struct
import sys
import time
import ssl
import urllib.request

from selenium import webdriver
from selenium.common.exceptions import StaleElementReferenceException, TimeoutException
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.action_chains import ActionChains
from selenium.webdriver.common.by import By
from selenium.webdriver.common.keys import Keys
from selenium.webdriver.support.ui import Select, WebDriverWait

WIDTH, HEIGHT = 1280, 800
# Long enough for the checks below to run while it captures (the take is
# aborted, not completed). On a loaded 2-core machine the first 100
# thumbnails took 12 to 42 s, and 2 runs in 12 reached Abort after a 60 s
# take had already completed.
TAKE_SECONDS = 120
MIN_THUMBNAILS = 100
THUMBNAILS_TIMEOUT_S = 45

# Counts thumbnails that decoded and are not all black (the canvas is
# same-origin: the images are object URLs of our own fetches).
NON_BLANK_THUMBNAILS_JS = """
const canvas = document.createElement("canvas");
const ctx = canvas.getContext("2d", {willReadFrequently: true});
let n = 0;
for (const img of document.querySelectorAll("#camera-grid .tile img")) {
  if (!img.complete || img.naturalWidth === 0) continue;
  canvas.width = img.naturalWidth;
  canvas.height = img.naturalHeight;
  ctx.drawImage(img, 0, 0);
  const px = ctx.getImageData(0, 0, canvas.width, canvas.height).data;
  for (let i = 0; i < px.length; i += 4) {
    if (px[i] > 16 || px[i + 1] > 16 || px[i + 2] > 16) { n += 1; break; }
  }
}
return n;
"""


class Check(Exception):
    pass


def png_size(path):
    with open(path, "rb") as f:
        head = f.read(24)
    return struct.unpack(">II", head[16:24])


class Console:
    def __init__(self, url, screenshots, cafile=None):
        options = webdriver.ChromeOptions()
        # Over HTTPS with a self-signed certificate: the browser takes it
        # (it cannot be handed a CA file); this script's own requests check
        # it against --cafile.
        options.accept_insecure_certs = cafile is not None
        self.ssl = ssl.create_default_context(cafile=cafile) if cafile else None
        options.binary_location = "/usr/bin/chromium"
        for arg in (
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--disable-background-networking",
            f"--window-size={WIDTH},{HEIGHT}",
        ):
            options.add_argument(arg)
        options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
        # When the take began capturing, by this script's clock.
        self.capturing_since = None
        self.driver = webdriver.Chrome(
            service=Service("/usr/bin/chromedriver"), options=options
        )
        # The viewport itself is 1280x800, whatever the window decorations.
        self.driver.execute_cdp_cmd(
            "Emulation.setDeviceMetricsOverride",
            {"width": WIDTH, "height": HEIGHT, "deviceScaleFactor": 1, "mobile": False},
        )
        # Keep every request's timing, to check the thumbnails' rate.
        self.driver.execute_cdp_cmd(
            "Page.addScriptToEvaluateOnNewDocument",
            {"source": "performance.setResourceTimingBufferSize(1000000);"},
        )
        self.url = url.rstrip("/")
        self.screenshots = screenshots

    def quit(self):
        self.driver.quit()

    def by_id(self, id_):
        return self.driver.find_element(By.ID, id_)

    def wait(self, what, condition, timeout=20):
        """Waits for `condition(driver)` to be truthy; fails naming `what`."""
        try:
            return WebDriverWait(
                self.driver,
                timeout,
                poll_frequency=0.1,
                ignored_exceptions=(StaleElementReferenceException,),
            ).until(condition)
        except TimeoutException:
            raise Check(f"timed out after {timeout} s waiting for {what}") from None

    def text_of(self, id_):
        return self.by_id(id_).text

    def shot(self, name):
        wide = self.driver.execute_script(
            "return document.documentElement.scrollWidth - window.innerWidth;"
        )
        if wide > 0:
            raise Check(f"{name}: the page scrolls {wide} px sideways at {WIDTH}x{HEIGHT}")
        path = os.path.join(self.screenshots, name)
        self.driver.save_screenshot(path)
        size = png_size(path)
        if size != (WIDTH, HEIGHT):
            raise Check(f"{name} is {size[0]}x{size[1]}, not {WIDTH}x{HEIGHT}")
        print(f"console: saved {path}", file=sys.stderr)

    def type_into(self, id_, text):
        field = self.by_id(id_)
        field.clear()
        field.send_keys(text)

    def scroll_to(self, id_):
        self.driver.execute_script(
            "document.getElementById(arguments[0]).scrollIntoView({block: 'start'});"
            "window.scrollBy(0, -64);",
            id_,
        )


def log_in(c, token, wrong_first=True):
    c.driver.get(c.url + "/")
    c.wait("the login form", lambda d: c.by_id("token").is_displayed())
    if c.by_id("app").is_displayed():
        raise Check("the console is open before logging in")
    if wrong_first:
        c.type_into("token", "not-the-token-0123456789")
        c.by_id("token").send_keys(Keys.ENTER)
        c.wait("the wrong-token error", lambda d: "Wrong token" in c.text_of("login-error"))
        if c.by_id("app").is_displayed():
            raise Check("a wrong token opened the console")
        c.shot("login.png")
    c.type_into("token", token)
    c.by_id("token").send_keys(Keys.ENTER)
    c.wait("the console after login", lambda d: c.by_id("app").is_displayed())
    c.wait("the panels to load", lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-ready") == "true")
    check_labels(c)
    kept = c.driver.execute_script("return sessionStorage.getItem('lightstage.token');")
    if kept != token:
        raise Check("the token is not kept in sessionStorage")
    if token in c.driver.current_url:
        raise Check("the token is in the URL")


UNLABELLED_JS = """
const named = (el) => (el.labels && el.labels.length > 0) || el.getAttribute("aria-label")
  || (el.tagName === "BUTTON" && el.textContent.trim() !== "");
return [...document.querySelectorAll("input, select, button, [role=button], canvas")]
  .filter((el) => !named(el)).map((el) => el.outerHTML.slice(0, 80));
"""


def check_labels(c):
    unlabelled = c.driver.execute_script(UNLABELLED_JS)
    if unlabelled:
        raise Check(f"controls without a label: {unlabelled}")


def field_errors(c):
    return {
        e.get_attribute("id"): e.text
        for e in c.driver.find_elements(By.CSS_SELECTOR, "#session-form .field-error")
        if e.text
    }


def plan_session(c):
    Select(c.by_id("kind")).select_by_value("group")
    Select(c.by_id("duration-unit")).select_by_value("seconds")
    c.type_into("k", "5")
    c.type_into("duration", str(TAKE_SECONDS))
    c.type_into("cameras", "all")
    c.type_into("fps", "90")
    c.type_into("gain", "0")
    # Flashes not acknowledged: the daemon's refusal goes beside the box,
    # naming its field once (it once read "photosensitivity_acknowledged:
    # `photosensitivity_acknowledged`: ...").
    c.type_into("exposure", "2500")
    if c.by_id("ack").is_selected():
        c.by_id("ack").click()
    c.by_id("plan").click()
    c.wait("the flash error", lambda d: c.text_of("ack-error") != "")
    ack_error = c.text_of("ack-error")
    if ack_error.count("photosensitivity_acknowledged") != 1 or "flash" not in ack_error:
        raise Check(f"the flash error should name its field once: {ack_error!r}")
    c.by_id("ack").click()
    # One frame period at 90 fps is 11,111 us: 20,000 is refused.
    c.type_into("exposure", "20000")
    c.by_id("plan").click()
    c.wait("the exposure error", lambda d: c.text_of("exposure-error") != "")
    errors = field_errors(c)
    if list(errors) != ["exposure-error"] or c.text_of("form-error"):
        raise Check(f"expected one error, beside exposure; got {errors} / {c.text_of('form-error')!r}")
    # Beside the field: in the same row as the input, which is marked invalid.
    row = c.by_id("exposure-error").find_element(By.XPATH, "..")
    if not row.find_elements(By.ID, "exposure"):
        raise Check("the exposure error is not in the exposure input's row")
    if c.by_id("exposure").get_attribute("aria-invalid") != "true":
        raise Check("the exposure input is not marked aria-invalid")
    if "exposure" not in errors["exposure-error"]:
        raise Check(f"the error does not name the exposure: {errors['exposure-error']!r}")
    if c.by_id("summary").is_displayed() or c.by_id("start").is_enabled():
        raise Check("a refused session shows a summary or enables Start")
    c.scroll_to("session")
    c.shot("session-error.png")

    c.type_into("exposure", "2500")
    c.by_id("plan").click()
    c.wait("the plan summary", lambda d: c.by_id("summary").is_displayed())
    if field_errors(c):
        raise Check(f"errors remain after fixing: {field_errors(c)}")
    summary = c.text_of("summary-list")
    frames = f"{TAKE_SECONDS * 90:,}"
    for expected in ("Frames", frames, "On disk", "Peak power", "Mean power", "140"):
        if expected not in summary:
            raise Check(f"the summary lacks {expected!r}: {summary!r}")
    c.wait("Start enabled", lambda d: c.by_id("start").is_enabled())
    return c.driver.execute_script("return document.querySelector('#summary-list dd').textContent;")


PREVIEW_TIMINGS_JS = """
return performance.getEntriesByType("resource")
  .filter((e) => e.name.includes("/preview.png"))
  .map((e) => [e.startTime, e.responseEnd]);
"""


def check_preview_rate(c):
    """At most 10 preview requests in any second, never two at once."""
    timings = sorted(c.driver.execute_script(PREVIEW_TIMINGS_JS))
    if len(timings) < MIN_THUMBNAILS:
        raise Check(f"only {len(timings)} preview requests were timed")
    for (_, end), (start, _) in zip(timings, timings[1:]):
        if start < end - 1:
            raise Check(f"two previews in flight at once: one ended at {end:.0f} ms, one started at {start:.0f} ms")
    starts = [s for s, _ in timings]
    busiest = max(sum(1 for t in starts[i:] if t < s + 999) for i, s in enumerate(starts))
    if busiest > 10:
        raise Check(f"{busiest} previews started within one second (at most 10)")
    span_s = (starts[-1] - starts[0]) / 1000
    print(
        f"console: {len(starts)} previews over {span_s:.1f} s ({len(starts) / span_s:.1f}/s), "
        f"at most {busiest} in any second",
        file=sys.stderr,
    )


def progress_value(c):
    return float(c.by_id("progress-bar").get_attribute("value"))


def capture(c):
    c.by_id("start").click()
    c.wait("capturing", lambda d: "capturing" in c.text_of("bar-state"), timeout=60)
    c.capturing_since = time.monotonic()
    if not c.by_id("abort").is_enabled():
        raise Check("Abort is not offered while capturing")
    c.wait("progress above 0", lambda d: progress_value(c) > 0)
    first = progress_value(c)
    c.wait("progress to rise", lambda d: progress_value(c) > first)
    text = c.text_of("progress-text")
    if "frames triggered" not in text or c.text_of("eta") in ("", "–"):
        raise Check(f"progress text {text!r}, ETA {c.text_of('eta')!r}")
    c.wait(
        f"{MIN_THUMBNAILS} non-blank thumbnails",
        lambda d: d.execute_script(NON_BLANK_THUMBNAILS_JS) >= MIN_THUMBNAILS,
        timeout=THUMBNAILS_TIMEOUT_S,
    )
    check_preview_rate(c)
    c.wait("the dome to show a lit step", lambda d: c.text_of("dome-badge").startswith("Frame "))
    c.driver.execute_script("window.scrollTo(0, 0);")
    c.shot("capturing.png")


def events_text(c):
    return c.text_of("events")


def mark_segments(c):
    c.type_into("segment-name", "sentence-1")
    c.by_id("mark-start").click()
    c.wait("the segment start event", lambda d: "segment sentence-1 start" in events_text(c))
    # The shortcut works outside text fields only: typed into the name
    # field, "]" is part of the name.
    c.driver.execute_script("document.activeElement.blur();")
    ActionChains(c.driver).send_keys("]").perform()
    c.wait("the segment end event (shortcut)", lambda d: "segment sentence-1 end" in events_text(c))


def camera_dialog(c):
    tile = c.driver.find_element(By.CSS_SELECTOR, '#camera-grid .tile[data-camera="7"]')
    c.driver.execute_script("arguments[0].scrollIntoView({block: 'center'});", tile)
    tile.send_keys(Keys.ENTER)
    c.wait("the camera dialog", lambda d: c.by_id("camera-dialog").is_displayed())
    c.wait(
        "the larger preview",
        lambda d: d.execute_script(
            "const i = document.getElementById('dialog-image');"
            "return i.src.startsWith('blob:') && i.complete && i.naturalWidth > 0;"
        ),
    )
    c.shot("camera-dialog.png")
    ActionChains(c.driver).send_keys(Keys.ESCAPE).perform()
    c.wait("the dialog to close", lambda d: not c.by_id("camera-dialog").is_displayed())


def abort(c, take_id):
    c.driver.execute_script("window.scrollTo(0, 0);")
    elapsed_s = time.monotonic() - c.capturing_since
    # An abort that comes after the take ended tests nothing: say so,
    # rather than time out waiting for a state it cannot reach.
    if "capturing" not in c.text_of("bar-state"):
        raise Check(
            f"the take was no longer capturing {elapsed_s:.0f} s in, when the console got to "
            f"Abort ({c.text_of('bar-state')!r}); it is planned for {TAKE_SECONDS} s"
        )
    print(f"console: Abort {elapsed_s:.1f} s into the {TAKE_SECONDS} s take", file=sys.stderr)
    c.by_id("abort").click()
    # Read in one script: the list is rebuilt on every state change, so an
    # element found a moment ago may be gone.
    row_state = (
        "return [...document.querySelectorAll('#takes-body tr')]"
        ".filter((r) => r.dataset.take === arguments[0]).map((r) => r.cells[1].textContent);"
    )
    c.wait(
        "the take aborted in the takes list",
        lambda d: d.execute_script(row_state, take_id) == ["aborted"],
    )
    c.wait("Abort to be withdrawn", lambda d: not c.by_id("abort").is_enabled())
    c.scroll_to("takes")
    c.shot("takes.png")
    # The last round of thumbnails after the take: until it ends, another
    # take starting would leave the round's cameras with no frame (404).
    c.wait(
        "the thumbnails' final round",
        lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-final-thumbnails") == take_id,
        timeout=40,
    )


def api_post(c, token, path, body=None):
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(c.url + path, data=data, method="POST")
    request.add_header("Authorization", f"Bearer {token}")
    if data is not None:
        request.add_header("Content-Type", "application/json")
    with urllib.request.urlopen(request, timeout=60, context=c.ssl) as answer:
        return json.load(answer)


# The controls a viewer may not use.
OPERATOR_CONTROLS = ("plan", "start", "stop", "abort", "mark-start", "mark-end")


def check_viewer_controls(c):
    """Every operator control is disabled and says why."""
    note = c.text_of("scope-note")
    if not c.by_id("scope-note").is_displayed() or "viewer" not in note or "operator token" not in note:
        raise Check(f"the viewer's reason is not shown in the bar: {note!r}")
    for id_ in OPERATOR_CONTROLS:
        control = c.by_id(id_)
        if control.is_enabled():
            raise Check(f"{id_} is enabled for a viewer")
        if "operator token" not in (control.get_attribute("title") or ""):
            raise Check(f"{id_} does not say why it is disabled: {control.get_attribute('title')!r}")


def watch_as_viewer(c, viewer_token, operator_token):
    """A viewer follows an operator's take over the event stream (its
    session cookie: EventSource sends no header) and sees its thumbnails,
    and can neither abort it nor plan or mark."""
    log_in(c, viewer_token, wrong_first=False)
    check_viewer_controls(c)
    created = api_post(
        c,
        operator_token,
        "/api/v1/sessions",
        {
            "pattern": {"kind": "olat"},
            "duration": {"seconds": 30},
            "cameras": [0, 1, 2, 3],
            "photosensitivity_acknowledged": True,
        },
    )
    take_id = created["take_id"]
    api_post(c, operator_token, f"/api/v1/takes/{take_id}/start")
    c.wait(
        "the viewer's console to follow the operator's take",
        lambda d: take_id in c.text_of("bar-state") and "capturing" in c.text_of("bar-state"),
        timeout=60,
    )
    c.wait("progress above 0 for the viewer", lambda d: progress_value(c) > 0)
    c.wait(
        "a thumbnail for the viewer",
        lambda d: d.execute_script(NON_BLANK_THUMBNAILS_JS) >= 1,
        timeout=THUMBNAILS_TIMEOUT_S,
    )
    check_viewer_controls(c)
    c.driver.execute_script("window.scrollTo(0, 0);")
    c.shot("viewer.png")
    api_post(c, operator_token, f"/api/v1/takes/{take_id}/abort")
    c.wait("the viewer to see the take end", lambda d: c.text_of("bar-state") == f"{take_id}: aborted")
    c.wait(
        "the viewer's final thumbnails",
        lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-final-thumbnails") == take_id,
        timeout=40,
    )
    return take_id


def abort_a_take_started_elsewhere(c, token):
    """A session script's take: the console follows it and can abort it."""
    created = api_post(
        c,
        token,
        "/api/v1/sessions",
        {
            "pattern": {"kind": "olat"},
            "duration": {"seconds": 30},
            "cameras": [0, 1, 2, 3],
            "photosensitivity_acknowledged": True,
        },
    )
    take_id = created["take_id"]
    api_post(c, token, f"/api/v1/takes/{take_id}/start")
    c.wait(
        "the console to follow the other take",
        lambda d: take_id in c.text_of("bar-state") and "capturing" in c.text_of("bar-state"),
    )
    c.driver.execute_script("window.scrollTo(0, 0);")
    c.by_id("abort").click()
    c.wait("the other take to end", lambda d: c.text_of("bar-state") == f"{take_id}: aborted")


# The refusals the script provokes on purpose, each as many times as it
# does (the flash refusal, then the exposure one): Chrome logs every 4xx
# answer as a SEVERE network entry. Anything else fails the run.
EXPECTED_REFUSALS = {
    ("/api/v1/auth", "401"): 1,
    ("/api/v1/sessions", "422"): 2,
}


def check_console_log(c, expected=EXPECTED_REFUSALS):
    unexpected = []
    left = dict(expected)
    for entry in c.driver.get_log("browser"):
        print(f"console: browser log {entry['level']} {entry['message']}", file=sys.stderr)
        if entry["level"] != "SEVERE":
            continue
        match = next(
            (
                r
                for r, n in left.items()
                if n > 0 and entry["source"] == "network" and r[0] in entry["message"] and r[1] in entry["message"]
            ),
            None,
        )
        if match is None:
            unexpected.append(entry["message"])
        else:
            left[match] -= 1
    if unexpected:
        raise Check(f"the browser console logged errors: {unexpected}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--url", required=True)
    parser.add_argument("--token", required=True, help="an operator (or admin) token")
    parser.add_argument("--viewer-token", required=True)
    parser.add_argument("--screenshots", required=True)
    parser.add_argument("--cafile", help="the certificate of an https:// --url")
    args = parser.parse_args()
    os.makedirs(args.screenshots, exist_ok=True)
    c = Console(args.url, args.screenshots, args.cafile)
    try:
        log_in(c, args.token)
        if c.by_id("scope-note").is_displayed():
            raise Check(f"an operator is told: {c.text_of('scope-note')!r}")
        take_id = plan_session(c)
        capture(c)
        mark_segments(c)
        camera_dialog(c)
        abort(c, take_id)
        abort_a_take_started_elsewhere(c, args.token)
        check_console_log(c)
        c.quit()
        # A second browser, with its own storage and cookies.
        c = Console(args.url, args.screenshots, args.cafile)
        watch_as_viewer(c, args.viewer_token, args.token)
        check_console_log(c, {})
    except Exception as e:  # a Check, or WebDriver's own
        print(f"console: FAILED: {type(e).__name__}: {e}", file=sys.stderr)
        try:
            c.driver.save_screenshot(os.path.join(args.screenshots, "failure.png"))
            for entry in c.driver.get_log("browser"):
                print(f"console: browser log {entry['level']} {entry['message']}", file=sys.stderr)
        finally:
            c.quit()
        return 1
    c.quit()
    print("console: every check held", file=sys.stderr)
    print(json.dumps({"take_id": take_id}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
