// The console's browser test (tests/tests/e2e/operator.rs): playwright-core drives Debian's Chromium.
const { chromium } = require(process.env.PLAYWRIGHT_CORE);
(async () => {
  const context = await chromium.launchPersistentContext(process.env.PROFILE, {
    executablePath: process.env.CHROMIUM, headless: true, viewport: { width: 1400, height: 1000 },
    args: ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
           "--disable-component-update", "--disable-sync"],
  });
  const page = context.pages()[0] || await context.newPage();
  const errors = [];
  page.on("pageerror", (e) => errors.push(String(e)));
  await page.goto(process.env.CONSOLE);
  if (page.url().includes("token=")) throw new Error("the token stayed in the address");
  await page.waitForFunction(() => document.body.dataset.map === "ready", null, { timeout: 90000 });
  await page.fill("#program-id", "console-1");
  await page.fill("#goals", "6 2 near");
  await page.click("#plan");
  await page.waitForFunction(() => document.body.dataset.planned === "console-1", null, { timeout: 60000 });
  await page.click("#check");
  await page.waitForSelector("#program-status[data-status=stored]", { timeout: 30000 });
  await page.click("#upload");
  await page.waitForSelector("#program-status[data-status=uploaded], #program-status[data-status=acknowledged], #program-status[data-status=completed]", { timeout: 30000 });
  await page.waitForSelector("#program-status[data-status=acknowledged], #program-status[data-status=completed]", { timeout: 90000 });
  // Some of the drive on the map and in the telemetry.
  await page.waitForFunction(() => document.querySelector("#telemetry").textContent.includes("moving") || document.querySelector("#program-status").dataset.status === "completed", null, { timeout: 60000 });
  await page.waitForTimeout(1500);
  await page.screenshot({ path: process.env.SCREENSHOT, fullPage: true });
  const status = await page.evaluate(async () => {
    const token = sessionStorage.getItem("vap-token");
    const r = await fetch("/api/v1/teleprograms/console-1", { headers: { Authorization: "Bearer " + token } });
    return r.json();
  });
  const shown = await page.textContent("#program-status");
  console.log(JSON.stringify({ status, shown, errors }));
  await context.close();
})().catch((e) => { console.error(e); process.exit(1); });
