// One headless Chromium for the browser tests: Debian's build, a throwaway profile, nothing fetched.
const fs = require('fs');
const os = require('os');
const path = require('path');
const { chromium } = require('playwright-core');

async function launch(timeoutMs, log) {
  const profile = fs.mkdtempSync(path.join(os.tmpdir(), 'lmag-chromium-'));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    headless: true,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
      '--disable-background-networking', '--disable-component-update', '--disable-sync'],
    viewport: { width: 1400, height: 1000 },
  });
  const page = context.pages()[0] || (await context.newPage());
  page.setDefaultTimeout(timeoutMs);
  page.on('pageerror', (err) => log(`page error: ${err.message}`));
  const close = async () => {
    await context.close();
    fs.rmSync(profile, { recursive: true, force: true });
  };
  return { page, close };
}

// On a failure: a full-page screenshot beside the test's own, then what ``details()`` reads from the page.
async function saveFailure(page, screenshot, log, details) {
  try {
    const failure = screenshot.replace(/\.png$/, '-failure.png');
    await page.screenshot({ path: failure, fullPage: true });
    log(`failure screenshot: ${failure}`);
    await details();
  } catch (inner) {
    log(`could not collect failure details: ${inner}`);
  }
}

function run(main, log) {
  main().then(() => log('PASS'), (err) => {
    console.error(`[browser] FAIL: ${err && err.stack ? err.stack : err}`);
    process.exit(1);
  });
}

module.exports = { launch, run, saveFailure };
