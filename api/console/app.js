// The console's entry point: log in, then wire the panels to the API.

import { setupLogin } from "./login.js";
import { setupSession } from "./session.js";
import { setupProgress } from "./progress.js";
import { setupStatus } from "./status.js";
import { setupDome } from "./dome.js";
import { setupCameras } from "./cameras.js";

async function start() {
  setupSession();
  setupProgress();
  setupStatus();
  const dome = await setupDome();
  setupCameras(dome ? dome.cameras : []);
  document.body.dataset.ready = "true";
}

setupLogin(start);
