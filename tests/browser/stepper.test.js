// Drives JupyterLab in headless Chromium: open 02_step_through_a_season.ipynb, run all cells, click Step,
// and find the new day and the Q-value heatmap in the page. Usage: node stepper.test.js <lab-url> <screenshot.png> <token>
// Exits non-zero (with the reason) on any failure. Uses Debian's Chromium; never downloads a browser.
'use strict';

const fs = require('fs');
const path = require('path');
const { launch, run, saveFailure } = require('./chromium');

const [labUrl, screenshot, token] = process.argv.slice(2);
const NOTEBOOK = '02_step_through_a_season.ipynb';
const STEPS = 5; // the notebook's default `steps` parameter: the day after "Run All"
const TIMEOUT_MS = Number(process.env.BROWSER_STEP_TIMEOUT_MS || 120_000);

function log(message) {
  console.log(`[browser ${new Date().toISOString().slice(11, 19)}] ${message}`);
}

async function dayShown(page) {
  const numbers = await page.locator('.lmag-day .lmag-day-number').allTextContents();
  return numbers.length ? Number(numbers[numbers.length - 1]) : NaN;
}

async function waitForDay(page, day) {
  await page.waitForFunction((target) => {
    const numbers = document.querySelectorAll('.lmag-day .lmag-day-number');
    return numbers.length > 0 && Number(numbers[numbers.length - 1].textContent) === target;
  }, day, { polling: 250 });
}

async function main() {
  const { page, close } = await launch(TIMEOUT_MS, log);
  try {

    log(`opening ${NOTEBOOK}`);
    await page.goto(`${labUrl}/lab/tree/${NOTEBOOK}?token=${token}`, { waitUntil: 'domcontentloaded' });
    await page.waitForFunction(() => window.jupyterapp && window.jupyterapp.shell.currentWidget
      && window.jupyterapp.shell.currentWidget.context
      && window.jupyterapp.shell.currentWidget.sessionContext.session
      && window.jupyterapp.shell.currentWidget.sessionContext.session.kernel
      && window.jupyterapp.shell.currentWidget.sessionContext.session.kernel.status === 'idle');
    log('kernel idle: running all cells');
    await page.evaluate(() => window.jupyterapp.commands.execute('notebook:run-all-cells'));

    await waitForDay(page, STEPS);
    log(`notebook ran: the stepper shows day ${await dayShown(page)}`);
    await page.waitForFunction(() => {
      const w = window.jupyterapp.shell.currentWidget;
      return w.sessionContext.session.kernel.status === 'idle';
    }, null, { polling: 250 });
    const errors = await page.locator('.jp-OutputArea-output[data-mime-type="application/vnd.jupyter.stderr"]').count();
    const tracebacks = await page.locator('.jp-RenderedText[data-mime-type="application/vnd.jupyter.error"]').count();
    if (tracebacks) throw new Error(`a cell raised (${tracebacks} error outputs)`);
    log(`no error outputs (${errors} stderr outputs)`);

    const step = page.locator('button.lmag-step').first();
    await step.scrollIntoViewIfNeeded();
    await step.click();
    log('clicked Step');
    await waitForDay(page, STEPS + 1);
    log(`the stepper shows day ${await dayShown(page)}`);

    if (process.env.BROWSER_DEBUG) {
      const info = await page.evaluate(() => Array.from(document.querySelectorAll('.js-plotly-plot')).map((el) => ({
        width: el._fullLayout && el._fullLayout.width, height: el._fullLayout && el._fullLayout.height,
        types: (el.data || []).map((d) => d.type), z: el.data && el.data[0] && JSON.stringify(el.data[0].z),
        x: el.data && el.data[0] && JSON.stringify(el.data[0].x), title: el.layout && JSON.stringify(el.layout.title),
        html: el.innerHTML.slice(0, 300), classes: el.className,
      })));
      log(`plots: ${JSON.stringify(info, null, 1)}`);
    }
    // The Q-value heatmap: a plotly figure whose title names the Q-values and whose heatmap layer is drawn.
    const heatmap = page.locator('.js-plotly-plot').filter({ hasText: 'Q-values' }).first();
    await heatmap.waitFor({ state: 'attached' });
    await heatmap.scrollIntoViewIfNeeded(); // plotly draws only a laid-out figure: bring it into view first
    await heatmap.waitFor({ state: 'visible' });
    await heatmap.locator('g.hm image, g.heatmaplayer image').first().waitFor({ state: 'attached' });
    const greedy = await heatmap.locator('g.scatterlayer path.point').count();
    if (greedy < 1) throw new Error('the greedy action is not marked on the heatmap');
    log(`heatmap found with ${greedy} marker(s)`);

    await heatmap.scrollIntoViewIfNeeded();
    await page.locator('.lmag-day').last().scrollIntoViewIfNeeded();
    fs.mkdirSync(path.dirname(screenshot), { recursive: true });
    await page.screenshot({ path: screenshot });
    log(`screenshot: ${screenshot}`);
  } catch (err) {
    await saveFailure(page, screenshot, log, async () => {
      log(`day labels: ${JSON.stringify(await page.locator('.lmag-day').evaluateAll((els) => els.map((e) => e.innerHTML)))}`);
      log(`status: ${JSON.stringify(await page.locator('.lmag-status').allTextContents())}`);
      const stderr = await page.locator('.jp-OutputArea-output[data-mime-type="application/vnd.jupyter.stderr"]').allTextContents();
      log(`stderr outputs: ${JSON.stringify(stderr.map((t) => t.slice(0, 500)))}`);
    });
    throw err;
  } finally {
    await close();
  }
}

run(main, log);
