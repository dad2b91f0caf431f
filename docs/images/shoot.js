// Takes a screenshot of Rerun's web viewer in headless Chromium, after it has rendered.
// How docs/images/rerun_optimal.png and rerun_adaptive.png were made (Debian's chromium,
// `npm install playwright-core` in a scratch folder), for S in optimal adaptive:
//   akfs-log view samples/walking_160x120 --strategy $S --rrd $S.rrd
//   rerun --serve-web --bind 127.0.0.1 $S.rrd &
//   node shoot.js "http://127.0.0.1:9090?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A9876%2Fproxy" rerun_$S.png 100000
// The last argument is how long to let the viewer load and draw (ms; the software rasterizer is slow).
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
