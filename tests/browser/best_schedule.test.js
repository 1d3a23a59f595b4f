// Drives JupyterLab in headless Chromium: open 01_reward_weights.ipynb, run all cells, click "Best schedule for
// these weights" (the notebook ends on RF5, so a new search starts) and wait for the timeline of the schedule
// found. Usage: node best_schedule.test.js <lab-url> <screenshot.png> <token>. Exits non-zero on any failure.
'use strict';

const fs = require('fs');
const path = require('path');
const { launch, run, saveFailure } = require('./chromium');

const [labUrl, screenshot, token] = process.argv.slice(2);
const NOTEBOOK = '01_reward_weights.ipynb';
const TIMEOUT_MS = Number(process.env.BROWSER_STEP_TIMEOUT_MS || 180_000);

function log(message) {
  console.log(`[browser ${new Date().toISOString().slice(11, 19)}] ${message}`);
}

// The timeline: the plotly figure titled "Best schedule found, reward <reward>" with its bars drawn.
async function waitForTimeline(page, reward) {
  const timeline = page.locator('.lmag-best-schedule .js-plotly-plot')
    .filter({ hasText: `Best schedule found, reward ${reward}` }).first();
  await timeline.waitFor({ state: 'attached' });
  await timeline.scrollIntoViewIfNeeded(); // plotly draws only a laid-out figure
  await timeline.locator('g.barlayer path').first().waitFor({ state: 'attached' });
  return timeline;
}

async function main() {
  const { page, close } = await launch(TIMEOUT_MS, log);
  try {
    log(`opening ${NOTEBOOK}`);
    await page.goto(`${labUrl}/lab/tree/${NOTEBOOK}?token=${token}`, { waitUntil: 'domcontentloaded' });
    // The lab restores the stepper test's tab too: wait until this notebook is the current one, kernel idle.
    await page.waitForFunction((name) => {
      const w = window.jupyterapp && window.jupyterapp.shell.currentWidget;
      return w && w.context && w.context.path === name && w.sessionContext && w.sessionContext.session
        && w.sessionContext.session.kernel && w.sessionContext.session.kernel.status === 'idle';
    }, NOTEBOOK, { polling: 250 });
    log('kernel idle: running all cells');
    await page.evaluate(() => window.jupyterapp.commands.execute('notebook:run-all-cells'));
    await waitForTimeline(page, '0.2,1,0.5,2'); // the notebook's own search, for its custom weights
    await page.waitForFunction(() => {
      const w = window.jupyterapp.shell.currentWidget;
      return w.sessionContext.session.kernel.status === 'idle';
    }, null, { polling: 250 });
    const tracebacks = await page.locator('.jp-RenderedText[data-mime-type="application/vnd.jupyter.error"]').count();
    if (tracebacks) throw new Error(`a cell raised (${tracebacks} error outputs)`);
    log('notebook ran: timeline of the custom weights drawn, no error outputs');

    const button = page.locator('button.lmag-best-schedule-run').first();
    await button.scrollIntoViewIfNeeded();
    await button.click();
    log('clicked "Best schedule for these weights" (the weights are now RF5)');
    const timeline = await waitForTimeline(page, 'RF5');
    const status = await page.locator('.lmag-best-schedule-status').first().textContent();
    if (!/under RF5/.test(status)) throw new Error(`the status does not report the RF5 search: ${status}`);
    log(`timeline of RF5 drawn; status: ${status.slice(0, 120)}`);
    await timeline.scrollIntoViewIfNeeded();
    fs.mkdirSync(path.dirname(screenshot), { recursive: true });
    await page.screenshot({ path: screenshot });
    log(`screenshot: ${screenshot}`);
  } catch (err) {
    await saveFailure(page, screenshot, log, async () => {
      log(`status: ${JSON.stringify(await page.locator('.lmag-best-schedule-status').allTextContents())}`);
    });
    throw err;
  } finally {
    await close();
  }
}

run(main, log);
