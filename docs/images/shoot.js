// Takes a screenshot of Rerun's web viewer in headless Chromium, after it has rendered.
const { chromium } = require('playwright-core');
(async () => {
  const [url, out, waitMs] = process.argv.slice(2);
  const browser = await chromium.launch({
    executablePath: '/usr/bin/chromium',
    args: ['--no-sandbox', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist'],
  });
  const page = await browser.newPage({ viewport: { width: 1600, height: 900 } });
  page.on('console', (m) => { if (m.type() === 'error') console.error('console:', m.text().slice(0, 200)); });
  await page.goto(url);
  await page.waitForTimeout(Number(waitMs || 30000));
  await page.screenshot({ path: out });
  await browser.close();
})();
