// Small per-frame metric plots (2D canvas): the line is drawn once into an offscreen canvas, each frame only
// blits it and draws the current-frame marker. Clicking or dragging on a plot seeks the timeline.

const W = 240;
const H = 64;
const PAD = { l: 40, r: 6, t: 4, b: 12 };

function fmt(v) {
  if (v === null || v === undefined || !Number.isFinite(v)) return '–';
  const a = Math.abs(v);
  if (a !== 0 && (a < 1e-3 || a >= 1e4)) return v.toExponential(1);
  return v.toPrecision(3);
}

export class Plots {
  constructor(container, series, frames, onSeek) {
    this.items = [];
    this.frames = Math.max(frames, 1);
    const names = Object.keys(series || {});
    if (!names.length) {
      const p = document.createElement('div');
      p.className = 'plots-empty';
      p.textContent = 'No per-frame metrics (track_metrics.json missing or without per-frame arrays).';
      container.appendChild(p);
      return;
    }
    const dpr = window.devicePixelRatio || 1;
    for (const name of names) {
      const values = series[name];
      const box = document.createElement('div');
      box.className = 'plot';
      const title = document.createElement('div');
      title.className = 'title';
      const label = document.createElement('span');
      label.textContent = name + ' ';
      const value = document.createElement('b');
      title.append(label, value);
      const canvas = document.createElement('canvas');
      canvas.width = W * dpr;
      canvas.height = H * dpr;
      canvas.style.width = W + 'px';
      canvas.style.height = H + 'px';
      box.append(title, canvas);
      container.appendChild(box);
      const base = document.createElement('canvas');
      base.width = canvas.width;
      base.height = canvas.height;
      const item = { name, values, canvas, base, value, dpr };
      this.drawBase(item);
      const seek = (ev) => {
        const r = canvas.getBoundingClientRect();
        const x = (ev.clientX - r.left - PAD.l) / (W - PAD.l - PAD.r);
        onSeek(Math.round(Math.min(1, Math.max(0, x)) * (this.frames - 1)));
      };
      canvas.addEventListener('pointerdown', (ev) => { canvas.setPointerCapture(ev.pointerId); seek(ev); });
      canvas.addEventListener('pointermove', (ev) => { if (ev.buttons) seek(ev); });
      this.items.push(item);
    }
  }

  xOf(i) { return PAD.l + (this.frames > 1 ? i / (this.frames - 1) : 0.5) * (W - PAD.l - PAD.r); }

  drawBase(item) {
    const ctx = item.base.getContext('2d');
    ctx.scale(item.dpr, item.dpr);
    const finite = item.values.filter((v) => v !== null && Number.isFinite(v));
    let lo = Math.min(...finite);
    let hi = Math.max(...finite);
    if (!(hi > lo)) { lo -= 0.5 * Math.abs(lo || 1); hi += 0.5 * Math.abs(hi || 1); }
    item.lo = lo;
    item.hi = hi;
    const yOf = (v) => PAD.t + (1 - (v - lo) / (hi - lo)) * (H - PAD.t - PAD.b);
    ctx.fillStyle = '#1d1f25';
    ctx.fillRect(0, 0, W, H);
    ctx.strokeStyle = '#30343d';
    ctx.lineWidth = 1;
    ctx.strokeRect(PAD.l + 0.5, PAD.t + 0.5, W - PAD.l - PAD.r - 1, H - PAD.t - PAD.b - 1);
    ctx.fillStyle = '#7d8494';
    ctx.font = '9px system-ui, sans-serif';
    ctx.textAlign = 'right';
    ctx.fillText(fmt(hi), PAD.l - 3, PAD.t + 8);
    ctx.fillText(fmt(lo), PAD.l - 3, H - PAD.b);
    ctx.textAlign = 'left';
    ctx.fillText('0', PAD.l, H - 2);
    ctx.textAlign = 'right';
    ctx.fillText(String(this.frames - 1), W - PAD.r, H - 2);
    ctx.strokeStyle = '#6fb1ff';
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    let pen = false;
    item.values.forEach((v, i) => {
      if (v === null || !Number.isFinite(v)) { pen = false; return; }
      const x = this.xOf(i);
      const y = yOf(v);
      if (pen) ctx.lineTo(x, y); else ctx.moveTo(x, y);
      pen = true;
    });
    ctx.stroke();
  }

  draw(frame) {
    for (const item of this.items) {
      const ctx = item.canvas.getContext('2d');
      ctx.setTransform(1, 0, 0, 1, 0, 0);
      ctx.drawImage(item.base, 0, 0);
      ctx.scale(item.dpr, item.dpr);
      const x = this.xOf(Math.min(frame, item.values.length - 1));
      ctx.strokeStyle = '#ff5a5a';
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      ctx.moveTo(x, PAD.t);
      ctx.lineTo(x, H - PAD.b);
      ctx.stroke();
      item.value.textContent = fmt(item.values[frame]);
    }
  }
}
