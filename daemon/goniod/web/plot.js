// The page's plot: BSDF against theta_o, one series per incidence, log axis, with dygraphs
// (Debian's libjs-dygraphs 2.2.1, global Dygraph). It draws what daemon/files plot.cpp draws:
// measured points with 1-sigma error bars (the lower end kept on the axis), no line through them,
// whole decades around the data and at most 8 below the top, readings at or below zero left out
// (a log axis cannot show them), the critical angle asin(1/n) dashed; and the fit's curve as a line
// per incidence, from goniod (GET /v1/runs/{id}/fits/{fit}/curve). Points below the detector's
// noise floor (flag below_floor) are drawn hollow.

const PALETTE = ['#1f77b4', '#d62728', '#2ca02c', '#9467bd', '#ff7f0e', '#8c564b', '#17becf'];  // plot.cpp's
const BELOW_FLOOR = 1 << 1;  // daemon/store store.hpp kFlagBelowFloor

// dygraphs' legend plugin writes style attributes (setAttribute('style'), inline style in its
// HTML), which the page's Content-Security-Policy refuses; the page draws its own legend instead.
// Every other part of dygraphs sets styles through the DOM (element.style), which the policy allows.
function withoutLegendPlugin() {
  if (Dygraph.PLUGINS.includes(Dygraph.Plugins.Legend))
    Dygraph.PLUGINS = Dygraph.PLUGINS.filter((p) => p !== Dygraph.Plugins.Legend);
}

function label(theta) { return String(Math.round(theta * 1e6) / 1e6); }

// Log-axis ticks as plot.cpp writes them: 1e-3 at a decade, two digits between.
function decade(v) {
  const e = Math.round(Math.log10(v));
  return Math.abs(v - Math.pow(10, e)) < 1e-9 * v ? `1e${e}` : v.toPrecision(2);
}

function el(tag, text, cls) {
  const e = document.createElement(tag);
  if (text !== undefined) e.textContent = text;
  if (cls) e.className = cls;
  return e;
}

export function makePlot(div, legendDiv, hoverDiv, stats) {
  withoutLegendPlugin();
  let graph = null;
  let measured = new Set();   // series names of measured points
  let flags = new Map();      // series name -> Map(row -> flags)
  let cells = new Map();      // series name -> Map(row -> sample)
  let critical = null;        // degrees, or null
  let counted = 0;            // points drawn in the draw under way

  // Vertical 1-sigma bars with small caps (dygraphs' own custom bars are a shaded band).
  function errorBars(e) {
    if (!measured.has(e.setName)) return;
    const ctx = e.drawingContext;
    ctx.strokeStyle = e.color;
    ctx.lineWidth = 1;
    ctx.beginPath();
    for (const p of e.points) {
      if (p.canvasy === null || Number.isNaN(p.canvasy)) continue;
      const top = e.plotArea.h * p.y_top + e.plotArea.y;
      const bottom = e.plotArea.h * p.y_bottom + e.plotArea.y;
      if (!Number.isFinite(top) || !Number.isFinite(bottom)) continue;
      ctx.moveTo(p.canvasx, top);
      ctx.lineTo(p.canvasx, bottom);
      ctx.moveTo(p.canvasx - 2, top);
      ctx.lineTo(p.canvasx + 2, top);
      ctx.moveTo(p.canvasx - 2, bottom);
      ctx.lineTo(p.canvasx + 2, bottom);
    }
    ctx.stroke();
  }

  function drawPoint(g, seriesName, ctx, cx, cy, color, size, row) {
    if (!measured.has(seriesName)) return;
    ++counted;
    const hollow = ((flags.get(seriesName) || new Map()).get(row) || 0) & BELOW_FLOOR;
    ctx.beginPath();
    ctx.arc(cx, cy, size, 0, 2 * Math.PI, false);
    if (hollow) {
      ctx.fillStyle = '#fff';
      ctx.fill();
      ctx.strokeStyle = color;
      ctx.lineWidth = 1.2;
      ctx.stroke();
    } else {
      ctx.fillStyle = color;
      ctx.fill();
    }
  }

  function underlay(ctx, area, g) {
    counted = 0;
    if (critical === null) return;
    ctx.save();
    ctx.strokeStyle = 'gray';
    ctx.setLineDash([6, 4]);
    ctx.beginPath();
    for (const x of [-critical, critical]) {
      const px = g.toDomXCoord(x);
      if (px < area.x || px > area.x + area.w) continue;
      ctx.moveTo(px, area.y);
      ctx.lineTo(px, area.y + area.h);
    }
    ctx.stroke();
    ctx.restore();
  }

  function hover(event, x, points) {
    const parts = [`theta_o ${label(x)} deg`];
    for (const p of points) {
      if (p.yval === null || Number.isNaN(p.yval)) continue;
      const s = (cells.get(p.name) || new Map()).get(p.idx);
      parts.push(s ? `${p.name}: ${s.bsdf.toPrecision(4)} +- ${s.bsdf_sigma.toPrecision(2)}` : `${p.name}: ${p.yval.toPrecision(4)}`);
    }
    hoverDiv.textContent = parts.join('; ');
  }

  function draw(samples, side, curve, sampleIndex) {
    const groups = new Map();
    let nonPositive = 0, belowFloor = 0;
    for (const s of samples) {
      if (s.masked || s.side !== side) continue;
      const t = Math.round(s.theta_i * 1e6) / 1e6;
      if (!groups.has(t)) groups.set(t, []);
      groups.get(t).push(s);
    }
    const incidences = [...groups.keys()].sort((a, b) => a - b);
    let lo = Infinity, hi = 0;
    for (const list of groups.values())
      for (const s of list)
        if (s.bsdf > 0) {
          lo = Math.min(lo, s.bsdf);
          hi = Math.max(hi, s.bsdf + s.bsdf_sigma);
        } else ++nonPositive;
    if (!(hi > 0)) {
      if (graph) { graph.destroy(); graph = null; }
      div.replaceChildren(el('p', `no positive ${side} sample to plot yet`, 'small'));
      legendDiv.replaceChildren();
      stats.plotted = 0;
      stats.fitLines = 0;
      return { points: 0, nonPositive, belowFloor };
    }
    const yMax = Math.ceil(Math.log10(hi));
    let yMin = Math.max(Math.floor(Math.log10(lo)), yMax - 8);
    if (yMin >= yMax) yMin = yMax - 1;
    const floor = Math.pow(10, yMin);

    const fits = new Map();
    if (curve && curve.curves)
      for (const c of curve.curves)
        if (c.side === side) fits.set(Math.round(c.theta_i * 1e6) / 1e6, c.points);

    // Rows by theta_o; a second sample at the same angle and incidence gets a row of its own.
    const rows = [];          // [x, cell, cell, ...]
    const rowsAt = new Map();  // x -> indices into rows
    const width = 1 + incidences.length + incidences.filter((t) => fits.has(t)).length;
    const rowFor = (x, col) => {
      const list = rowsAt.get(x) || [];
      for (const i of list) if (rows[i][col] === null) return i;
      rows.push([x, ...new Array(width - 1).fill(null)]);
      list.push(rows.length - 1);
      rowsAt.set(x, list);
      return rows.length - 1;
    };
    const labels = ['theta_o'];
    const colors = [];
    const series = {};
    const placed = [];  // [seriesName, sample, column] to map onto the sorted rows
    measured = new Set();
    incidences.forEach((t, k) => {
      const name = `theta_i ${label(t)} deg`;
      labels.push(name);
      colors.push(PALETTE[k % PALETTE.length]);
      series[name] = { strokeWidth: 0, drawPoints: true, pointSize: 2.5 };
      measured.add(name);
      const col = labels.length - 1;
      for (const s of groups.get(t)) {
        if (!(s.bsdf > 0)) continue;
        const i = rowFor(s.theta_o, col);
        rows[i][col] = [Math.max(s.bsdf - s.bsdf_sigma, floor), s.bsdf, s.bsdf + s.bsdf_sigma];
        placed.push([name, s, rows[i]]);
        if (s.flags & BELOW_FLOOR) ++belowFloor;
      }
    });
    incidences.forEach((t, k) => {
      if (!fits.has(t)) return;
      const name = `fit, theta_i ${label(t)} deg`;
      labels.push(name);
      colors.push(PALETTE[k % PALETTE.length]);
      // One line through the other incidences' angles too (their rows have no value of this curve).
      series[name] = { strokeWidth: 1.5, drawPoints: false, connectSeparatedPoints: true };
      const col = labels.length - 1;
      for (const [x, v] of fits.get(t)) if (v > 0 && v >= floor / 10) rows[rowFor(x, col)][col] = [v, v, v];
    });
    rows.sort((a, b) => a[0] - b[0]);
    const index = new Map(rows.map((r, i) => [r, i]));
    flags = new Map();
    cells = new Map();
    for (const [name, s, row] of placed) {
      if (!cells.has(name)) { cells.set(name, new Map()); flags.set(name, new Map()); }
      cells.get(name).set(index.get(row), s);
      flags.get(name).set(index.get(row), s.flags);
    }
    critical = sampleIndex > 1 ? Math.asin(1 / sampleIndex) * 180 / Math.PI : null;

    const options = {
      labels, colors, series, file: rows,
      customBars: true, logscale: true, drawPoints: true, strokeWidth: 0, pointSize: 2.5,
      valueRange: [floor, Math.pow(10, yMax)],
      xRangePad: 8,
      xlabel: 'theta_o (deg)', ylabel: side === 'reflection' ? 'BRDF (1/sr)' : 'BTDF (1/sr)',
      plotter: [errorBars, Dygraph.Plotters.linePlotter],
      drawPointCallback: drawPoint,
      underlayCallback: underlay,
      drawCallback: () => {
        stats.plotted = counted;
        stats.fitLines = labels.filter((l) => l.startsWith('fit,')).length;
        stats.draws += 1;
      },
      highlightCallback: hover,
      unhighlightCallback: () => { hoverDiv.textContent = ''; },
      axes: {
        y: { logscale: true, axisLabelWidth: 56, axisLabelFormatter: (v) => decade(v) },
        x: { axisLabelFormatter: (v) => label(v) },
      },
    };
    if (!graph || !graph.getOption) {
      div.replaceChildren();
      graph = new Dygraph(div, rows, options);
      window.addEventListener('resize', () => { if (graph) graph.resize(); });
    } else {
      graph.updateOptions(options);
    }

    legendDiv.replaceChildren(...incidences.map((t, k) =>
      el('span', `theta_i ${label(t)} deg${fits.has(t) ? ' (line: fit)' : ''}`, `key c${k % PALETTE.length}`)));
    if (belowFloor) legendDiv.append(el('span', 'hollow: below the noise floor'));
    return { points: counted, nonPositive, belowFloor };
  }

  return {
    draw,
    destroy() { if (graph) graph.destroy(); graph = null; },
  };
}
