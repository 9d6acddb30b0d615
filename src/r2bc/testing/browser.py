"""What the browser tests and benchmarks/studio.py share: Chromium's switches for a headless machine, and a
gamepad stubbed into the page (``navigator.getGamepads``), pressed with ``window.__press(button)``."""

GAMEPAD = """
window.__pad = {id: 'Xbox 360 Controller (stub)', index: 0, connected: true, mapping: 'standard', timestamp: 0,
  axes: [0, 0, 0, 0], buttons: Array.from({length: 17}, () => ({pressed: false, touched: false, value: 0}))};
navigator.getGamepads = () => [window.__pad];
window.__press = (b) => { window.__pad.buttons[b] = {pressed: true, touched: true, value: 1};
  setTimeout(() => { window.__pad.buttons[b] = {pressed: false, touched: false, value: 0}; }, 150); };
"""
LAUNCH_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
               "--no-first-run", "--disable-sync", "--disable-quic"]
